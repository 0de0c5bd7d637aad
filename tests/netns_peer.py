"""A team member, or an intruder, on a host of its own: the network tests' Zenoh client.

Run inside a namespace (``ip netns exec NS python tests/netns_peer.py ...``)::

    netns_peer.py MISSION UAV --uavs uav1,uav2 --out FILE [--seconds S] [--phase P]
                  [--forge-as OTHER] [--no-state] [--zenoh-* ...]

Opens a :class:`~companion.comms.bus.CoopBus` as ``UAV`` of mission id ``MISSION`` with the
Zenoh options given (a client of the router); for ``S`` seconds publishes its state with
phase ``P`` twice a second (unless ``--no-state``) and, with ``--forge-as OTHER``, a state
that claims to be ``OTHER`` (phase ``forged``) on ``OTHER``'s key; records every state it
hears. Writes
``FILE``: ``{"opened", "error", "members" (every member seen), "heard": {uav: [phases]},
"drops"}``. Exit 0,
or 3 when the session could not be opened (refused).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from companion.comms.bus import CoopBus, MonotonicClock
from companion.comms.config import add_zenoh_arguments, zenoh_config
from companion.comms.messages import StateMsg


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("mission")
    p.add_argument("uav")
    p.add_argument("--uavs", required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--phase", default="member")
    p.add_argument("--forge-as", default=None)
    p.add_argument("--no-state", action="store_true", help="publish no state of its own")
    add_zenoh_arguments(p)
    args = p.parse_args()
    doc: dict = {"opened": False, "error": None, "members": [], "heard": {}, "drops": {}}
    try:
        bus = CoopBus.open(zenoh_config(args), args.mission, args.uav, args.uavs.split(","),
                           MonotonicClock())
    except Exception as exc:  # zenoh's ZError: refused or unreachable
        doc["error"] = str(exc)[:300]
        args.out.write_text(json.dumps(doc))
        return 3
    doc["opened"] = True
    heard: dict[str, list[str]] = {}
    members: set[str] = set()
    deadline = time.monotonic() + args.seconds
    with bus:
        while time.monotonic() < deadline:
            if not args.no_state:
                bus.publish_state(phase=args.phase)
            if args.forge_as is not None:
                forged = StateMsg(**{**bus.header(), "uav": args.forge_as}, t_s=time.time(),
                                  epoch=0, phase="forged")
                bus.publish(bus.keys.state(args.forge_as), forged)
            members |= bus.members()
            for event in bus.wait_events(time.monotonic() + 0.5):
                if isinstance(event, StateMsg):
                    heard.setdefault(event.uav, []).append(event.phase)
        doc.update(members=sorted(members), heard=heard, drops=bus.drops)
    args.out.write_text(json.dumps(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
