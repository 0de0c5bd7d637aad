"""``companion router``: the team's Zenoh router (the ground station's), where ``zenohd`` is not.

A Zenoh session opened in router mode is a full Zenoh router: vehicles in client mode connect
to it (``companion fly --zenoh-mode client --zenoh-connect tls/HOST:7447 ...``) and it routes
between them. ``zenohd --config FILE`` with the same settings does the same job.

Contract
--------
Options::

    --mission FILE            enable the team's access control for this mission
                              (companion.comms.config.team_acl): each vehicle publishes only
                              on its own keys, sources only threat reports, nothing else
    --source ID               a non-vehicle client of the ACL (repeatable; default "sensor")
    --out DIR                 write DIR/router.json (who connected, what was refused)
    --zenoh-*                 listen endpoints, TLS, user/password dictionary, as
                              ``companion fly`` (companion.comms.config); the mode is router

With ``--mission`` the clients are named by their certificate's common name when
``--zenoh-tls-mtls`` is given and by their user name when ``--zenoh-auth-dictionary`` is:
one of the two is required.

Prints ``router listening on [ENDPOINT, ...]`` once open; runs until SIGTERM / SIGINT
(exit 0). Exit 2: bad input.

What it refused: Zenoh reports refusals only in its log, so the router reads its own
(its stdout and stderr go through a pipe it reads; every line goes on to ``stderr``, stdout
carries only the ready line and the last one) and keeps, in
``DIR/router.json`` (rewritten at each change)::

    {"listen": [...], "acl": bool,
     "accepted": [{"t_unix_s", "remote", "common_name"}],      # TLS links accepted
     "refused": [{"t_unix_s", "kind", "detail", "remote", "common_name",
                  "subject", "message", "key"}],
     "refused_counts": {"tls": n, "password": n, "acl": n}}

``kind`` is ``tls`` (a certificate the CA did not sign, or none), ``password`` (an unknown
user or a wrong password; ``remote`` / ``common_name`` of the TLS link accepted last before
it: Zenoh's log line does not name the link, so with clients connecting at once this may
name another one) or
``acl`` (a message denied: ``subject`` as Zenoh names the client, ``message`` e.g.
``Put (ingress)``, ``key``). The patterns are Zenoh 1.x's log lines
(``tests/test_netns_security.py`` checks them against the Zenoh installed).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import re
import signal
import sys
import threading
import time
import types
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from companion.files import write_json_atomic
from companion.mission import MissionError, load_mission

__all__ = ["RefusalLog", "register", "run"]

log = logging.getLogger(__name__)

# what the router logs about links and access (the rest at warn)
_LOG_FILTER = (
    "warn,zenoh_link_tls::unicast=debug,zenoh_transport::unicast::establishment::accept=debug"
)
_ACL_FILTER = ",zenoh::net::routing::interceptor=trace"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_ACCEPTED = re.compile(
    r"Accepted TLS connection on \S+: (?P<remote>\S+?)\. Common Name: (?P<cn>.*?)\.?$"
)
_BAD_CERT = re.compile(r"zenoh_link_tls::unicast: (?P<detail>(invalid peer certificate|"
                       r"peer sent no certificates|received fatal alert)[^.]*)")
_BAD_PASSWORD = re.compile(r"UsrPwd extension - Recv OpenSyn\. (?P<detail>Invalid [^.]*)")
_DENIED = re.compile(r"access_control: \S+ on (?P<subject>\S+) is unauthorized to "
                     r"(?P<message>.+?) on (?P<key>\S+)$")
_INTERCEPTED = "Msg intercepted!"


class RefusalLog:
    """Reads the router's log lines; keeps what was accepted and refused (module docstring)."""

    def __init__(self, out_path: Path | None, listen: list[str], acl: bool) -> None:
        self.out_path = out_path
        self.doc: dict[str, Any] = {"listen": listen, "acl": acl, "accepted": [],
                                    "refused": [], "refused_counts": {}}
        self._counts: Counter[str] = Counter()
        self._last_link: dict[str, Any] = {"remote": None, "common_name": None}
        self._pending_denial: dict[str, Any] | None = None
        self._lock = threading.Lock()

    def line(self, raw: str) -> None:
        """Take one log line."""
        text = _ANSI.sub("", raw).rstrip()
        changed = False
        with self._lock:
            if (m := _ACCEPTED.search(text)) is not None:
                self._last_link = {"remote": m["remote"], "common_name": m["cn"]}
                self.doc["accepted"].append({"t_unix_s": time.time(), **self._last_link})
                changed = True
            elif (m := _BAD_CERT.search(text)) is not None:
                changed = self._refuse("tls", m["detail"])
            elif (m := _BAD_PASSWORD.search(text)) is not None:
                changed = self._refuse("password", m["detail"], **self._last_link)
            elif (m := _DENIED.search(text)) is not None:
                self._pending_denial = {"subject": m["subject"], "message": m["message"],
                                        "key": m["key"]}
            elif _INTERCEPTED in text and self._pending_denial is not None:
                denial, self._pending_denial = self._pending_denial, None
                changed = self._refuse("acl", f"{denial['message']} on {denial['key']}",
                                       **denial)
        if changed:
            self.write()

    def _refuse(self, kind: str, detail: str, **fields: Any) -> bool:
        self._counts[kind] += 1
        self.doc["refused_counts"] = dict(self._counts)
        if len(self.doc["refused"]) < 200:  # counts go on; the list keeps the first ones
            self.doc["refused"].append({"t_unix_s": time.time(), "kind": kind,
                                        "detail": detail, **fields})
        return True

    def write(self) -> None:
        if self.out_path is None:
            return
        with self._lock:
            doc = json.loads(json.dumps(self.doc))
        try:
            write_json_atomic(self.out_path, doc, indent=1)
        except OSError:
            log.exception("could not write %s", self.out_path)


@contextlib.contextmanager
def _log_through(on_line: Any) -> Iterator[IO[bytes]]:
    """Route file descriptors 1 and 2 (Zenoh logs to stdout, Python to stderr) through a
    pipe this process reads; every line goes on to the original stderr. Yields the original
    stdout (for the ready line, which must be the first thing on it)."""
    saved_out, saved_err = os.dup(1), os.dup(2)
    read_fd, write_fd = os.pipe()
    os.dup2(write_fd, 1)
    os.dup2(write_fd, 2)
    os.close(write_fd)
    err: IO[bytes] = os.fdopen(saved_err, "wb", buffering=0)
    out: IO[bytes] = os.fdopen(saved_out, "wb", buffering=0)

    def pump() -> None:
        with os.fdopen(read_fd, "rb") as pipe:
            for raw in iter(pipe.readline, b""):
                err.write(raw)
                with contextlib.suppress(Exception):
                    on_line(raw.decode("utf-8", "replace"))

    t = threading.Thread(target=pump, name="router-log", daemon=True)
    t.start()
    try:
        yield out
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(out.fileno(), 1)  # the pipe's last writers closed: the pump ends
        os.dup2(err.fileno(), 2)
        t.join(timeout=2.0)
        out.close()
        err.close()


def register(sub: Any) -> None:
    """Add the ``router`` subcommand to the ``companion`` CLI."""
    from companion.comms.config import add_zenoh_arguments

    p = sub.add_parser("router", help="the team's Zenoh router (ground station)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mission", type=Path, default=None, help="enable the team's ACL")
    p.add_argument("--source", action="append", default=None, metavar="ID")
    p.add_argument("--out", type=Path, default=None, metavar="DIR")
    add_zenoh_arguments(p)
    p.set_defaults(func=run)


def router_config(args: argparse.Namespace) -> tuple[Any, bool]:
    """The router's :class:`zenoh.Config` and whether access control is on (ValueError)."""
    from companion.comms.config import team_acl, zenoh_config

    args.zenoh_mode = "router"
    conf = zenoh_config(args)
    if args.mission is None:
        return conf, False
    mission = load_mission(args.mission)
    acl = team_acl(
        mission.name,
        [u.id for u in mission.uavs],
        args.source if args.source is not None else ["sensor"],
        by_cert=bool(args.zenoh_tls_mtls),
        by_user=args.zenoh_auth_dictionary is not None,
    )
    conf.insert_json5("access_control", json.dumps(acl))
    return conf, True


def run(args: argparse.Namespace) -> int:
    """Entry point of ``companion router`` (exit code)."""
    import zenoh

    try:
        conf, acl = router_config(args)
    except ValueError as exc:
        raise MissionError("(command line)", "--mission / --zenoh-*", None, str(exc)) from None
    listen = list(args.zenoh_listen or [])
    refusals = RefusalLog(None if args.out is None else args.out / "router.json", listen, acl)
    stop = threading.Event()

    def handler(_signum: int, _frame: types.FrameType | None) -> None:
        stop.set()

    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, handler)
    with _log_through(refusals.line) as stdout:
        zenoh.init_log_from_env_or(_LOG_FILTER + (_ACL_FILTER if acl else ""))
        session = zenoh.open(conf)
        try:
            refusals.write()
            stdout.write(f"router listening on {listen or ['(zenoh default)']}\n".encode())
            while not stop.wait(0.5):
                pass
        finally:
            session.close()
    refusals.write()
    counts = refusals.doc["refused_counts"]
    print(f"companion router: stopped; refused {counts or 'nothing'}", flush=True)
    return 0
