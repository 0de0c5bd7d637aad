"""A stand-in for ``companion fly`` that the runner tests start through ``--fly-cmd``.

It accepts the command line the runner gives ``companion fly`` and behaves as the environment
says, so the runner's supervision and reporting are tested with real processes:

- ``FAKE_FLY_DIR``: folder where it writes ``<uav>.json`` ({"pid", "grandchild", "argv"});
- ``FAKE_FLY_MODES``: JSON ``{uav or "*": mode}`` with mode one of
  ``complete`` (writes status files, a per-vehicle report visiting its share of the
  targets and a .rrd part, exits 0), ``hang`` (waits forever, with a grandchild in its
  process group), ``stubborn`` (like hang, but ignores SIGTERM), ``crash`` (waits until
  every other vehicle's file exists, then exits 3), ``popups`` (joins Zenoh with its
  options, publishes two states: one at every pop-up of the mission for uav1 — a point
  test —, far away for the others; waits up to 60 s for the pop-up sensor's threat reports,
  lists them in its report's ``popups_known`` and completes like ``complete``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from companion.log import MissionLog
from companion.mission import load_mission


def _write(path: Path, doc: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, path)


def _hear_popups(args: argparse.Namespace) -> dict:
    from companion.comms import CoopBus, MonotonicClock
    from companion.comms.config import peer_config

    mission = load_mission(args.mission)
    ids = [u.id for u in mission.uavs]
    clock = MonotonicClock()
    conf = peer_config([args.zenoh_listen], args.zenoh_connect)
    with CoopBus.open(conf, mission.name, args.uav, ids, clock, extra_sources=["sensor"]) as bus:
        # the sensor is the only non-vehicle peer: wait until it hears us (a state of ours
        # reaches it only once its link is up, so publish until a report comes back)
        want = set(mission.popup_ids()) if args.uav == ids[0] else set()
        deadline = clock.now() + 60.0
        k = 0
        while not want <= set(bus.threats()) and clock.now() < deadline:
            for p in mission.popup_threats:
                e, n = (p.position_m if want else (1e6, 1e6))
                bus.publish_state(t_s=float(k), phase="flying", east_m=e, north_m=n)
                k += 1
            bus.wait(lambda: want <= set(bus.threats()), clock.now() + 0.5)
        if not want:
            return {}
        return {pid: [r.east_m, r.north_m] for pid, r in bus.threats().items()}


def _complete(args: argparse.Namespace, popups_known: dict | None = None) -> int:
    mission = load_mission(args.mission)
    ids = [u.id for u in mission.uavs]
    i = ids.index(args.uav)
    mine = [t for j, t in enumerate(mission.targets) if j % len(ids) == i]
    start = np.asarray(mission.uav(args.uav).start_m, dtype=float)
    out = Path(args.out)
    status = out / "vehicles" / f"{args.uav}.status.json"
    _write(status, {"t_s": 0.0, "phase": "flying", "target": mine[0].id, "targets_done": []})
    t = np.arange(0.0, 60.0, 0.1)
    goal = np.asarray(mine[0].position_m, dtype=float)
    pts = start + (goal - start) * (t / t[-1])[:, None]
    heading = float(np.arctan2(*(goal - start)[::-1]))
    with MissionLog(
        out / "rrd" / f"{args.uav}.rrd", recording_id=args.recording_id, process_name=args.uav
    ) as log:
        log.chosen_path(args.uav, mine[0].id, np.vstack([start, goal]), 0.0)
        for k in range(len(t)):
            log.pose(args.uav, float(t[k]), float(pts[k, 0]), float(pts[k, 1]), heading)
        log.event(60.0, f"{args.uav} done")
    teams = [
        {"epoch": 1, "target": tg.id, "members": [args.uav], "t_start_s": 0.0, "tot_s": 60.0}
        for tg in mine
    ]
    _write(
        out / "vehicles" / f"{args.uav}.json",
        {
            "uav": args.uav,
            "status": "complete",
            "reason": None,
            "events": [{"t_s": 60.0, "kind": "arrival", "uav": args.uav, "target": mine[0].id}],
            "teams": teams,
            "arrivals_s": {tg.id: 60.0 for tg in mine},
            "track": {
                "t_s": t.tolist(),
                "east_m": pts[:, 0].tolist(),
                "north_m": pts[:, 1].tolist(),
                "heading_rad": [heading] * len(t),
            },
            "commanded_turn_rate_max_deg_s": 0.0,
            "replans": 0,
            "popups_known": popups_known or {},
        },
    )
    done = [tg.id for tg in mine]
    _write(status, {"t_s": 60.0, "phase": "complete", "target": None, "targets_done": done})
    return 0


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("mission")
    p.add_argument("--uav", required=True)
    p.add_argument("--mavlink", required=True)
    p.add_argument("--zenoh-listen", required=True)
    p.add_argument("--zenoh-connect", action="append", default=[])
    p.add_argument("--out", required=True)
    p.add_argument("--recording-id", required=True)
    p.add_argument("--speedup", type=float)
    args = p.parse_args()
    modes = json.loads(os.environ.get("FAKE_FLY_MODES", "{}"))
    mode = modes.get(args.uav, modes.get("*", "complete"))
    record = Path(os.environ["FAKE_FLY_DIR"])
    grandchild = None
    if mode in ("hang", "stubborn"):
        if mode == "stubborn":
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        grandchild = subprocess.Popen(["sleep", "600"]).pid
    _write(
        record / f"{args.uav}.json",
        {"pid": os.getpid(), "grandchild": grandchild, "argv": sys.argv[1:], "mode": mode},
    )
    if mode == "complete":
        return _complete(args)
    if mode == "popups":
        return _complete(args, _hear_popups(args))
    if mode == "crash":
        others = [u.id for u in load_mission(args.mission).uavs if u.id != args.uav]
        deadline = time.monotonic() + 60.0
        while not all((record / f"{u}.json").exists() for u in others):
            if time.monotonic() > deadline:
                return 4
            time.sleep(0.05)
        return 3
    while True:
        signal.pause()


if __name__ == "__main__":
    raise SystemExit(main())
