"""A stand-in for ``companion sitl`` that the runner tests start through ``--sitl-cmd``.

It accepts the SITL's command line, prints the ready lines the runner waits for
(``vehicle i: sysid s  udp:127.0.0.1:PORT``), then behaves as ``FAKE_SITL_MODE`` says:
``serve`` (wait until SIGTERM, print the stop line, exit 0), ``die-early`` (exit 5 before it
is ready), ``die-later`` (exit 6 once every fake fly has written its record in
``FAKE_FLY_DIR``). With ``FAKE_SITL_ARGV`` set, it writes its arguments to that file.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

from companion.mission import load_mission


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--mission", required=True)
    p.add_argument("--vehicles", type=int, required=True)
    p.add_argument("--speedup")
    p.add_argument("--flavor")
    p.add_argument("--base-port", type=int, required=True)
    p.add_argument("--no-tcp", action="store_true")
    p.add_argument("--airborne", action="store_true")
    args = p.parse_args()
    if "FAKE_SITL_ARGV" in os.environ:
        Path(os.environ["FAKE_SITL_ARGV"]).write_text(" ".join(sys.argv[1:]))
    mode = os.environ.get("FAKE_SITL_MODE", "serve")
    if mode == "die-early":
        return 5
    print(f"SITL fake x{args.vehicles}", flush=True)
    for i in range(args.vehicles):
        print(f"vehicle {i}: sysid {i + 1}  udp:127.0.0.1:{args.base_port + 10 * i}", flush=True)
    if mode == "die-later":
        uavs = [u.id for u in load_mission(args.mission).uavs]
        record = Path(os.environ["FAKE_FLY_DIR"])
        deadline = time.monotonic() + 60.0
        while not all((record / f"{u}.json").exists() for u in uavs):
            if time.monotonic() > deadline:
                return 7
            time.sleep(0.05)
        return 6
    signal.signal(signal.SIGTERM, lambda *_: None)
    signal.pause()
    print("SITL stopped at sim time 0.0 s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
