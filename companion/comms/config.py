"""Zenoh session configuration from the command line or a file.

Contract
--------
:func:`add_zenoh_arguments` adds the ``--zenoh-*`` options to an argparse parser;
:func:`zenoh_config` turns the parsed namespace (or any object with those attributes) into a
:class:`zenoh.Config`. Precedence: the JSON5 file (``--zenoh-config``) first, then the options
given on the command line, then ``--zenoh-set KEY=JSON5`` overrides, last.

Defaults are the embedded ones (one laptop, no router): peer mode, multicast scouting off,
explicit endpoints, listening on ``tcp/127.0.0.1:0`` unless told otherwise. A vehicle joins a
router (``zenohd``) on another machine with ``--zenoh-connect tcp/HOST:7447``; links that leave
the machine can use TLS (``tls/HOST:7447`` endpoints with ``--zenoh-tls-root-ca`` ...) and
user/password authentication (``transport/auth/usrpwd``); those options are passed through to
Zenoh unchanged.

Lost peers: Zenoh declares a peer gone when its link closes (immediately when its process dies,
the kernel closes the socket) or when no traffic arrives for the link *lease*. The default
here is ``lease_ms = 2000`` with 4 keep-alives per lease (Zenoh's own default is 10 s), so a
frozen or unplugged vehicle leaves the team within about 2 s and a lost vehicle is out of the
plan well within the 3 s the issue asks for (``tests/test_comms_membership.py`` measures it).

A client (``--zenoh-mode client``, a vehicle of a team behind a router) waits for its router
up to ``CLIENT_CONNECT_TIMEOUT_S`` (60 s), trying again every 1-4 s (Zenoh's retry), where
Zenoh's own default gives up at the first failed attempt: a companion that boots before the
ground station, or whose first ARP request a lossy radio drops (``EHOSTUNREACH``), would
otherwise exit. A ``--zenoh-config`` file keeps its own ``connect/timeout_ms``.

Access control (:func:`team_acl`): the router of a team (``companion router --mission``)
lets each vehicle publish (put, delete, reply, liveliness token) only on the keys that end in
its own id (``coop/<mission>/**/<uav>``) and on ``threats/*``, and follow (subscribe, query,
liveliness) the whole mission; non-vehicle sources (the pop-up sensor) only publish threat
reports; anything else is denied. A client is named by its certificate's common name (mutual
TLS) and/or its user name (``usrpwd``), both equal to its id.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

__all__ = [
    "CLIENT_CONNECT_TIMEOUT_S",
    "DEFAULT_LEASE_MS",
    "add_zenoh_arguments",
    "loopback_mesh",
    "peer_config",
    "team_acl",
    "zenoh_config",
]

DEFAULT_LEASE_MS = 2000
CLIENT_CONNECT_TIMEOUT_S = 60.0  # a client's wait for its router at open (module docstring)
_KEEP_ALIVE_PER_LEASE = 4


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--zenoh-*`` options (all optional) to ``parser``."""
    g = parser.add_argument_group("zenoh", "the team's Zenoh session (see companion.comms.config)")
    g.add_argument(
        "--zenoh-config",
        type=Path,
        default=None,
        metavar="FILE",
        help="Zenoh JSON5 configuration file, applied first",
    )
    g.add_argument(
        "--zenoh-mode",
        choices=("peer", "client", "router"),
        default=None,
        help="Zenoh mode (default peer)",
    )
    g.add_argument(
        "--zenoh-listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7451 (repeatable)",
    )
    g.add_argument(
        "--zenoh-connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint of a peer or router (zenohd), e.g. tcp/HOST:7447 (repeatable)",
    )
    g.add_argument(
        "--zenoh-multicast",
        action="store_true",
        help="enable multicast scouting (off by default: explicit endpoints)",
    )
    g.add_argument(
        "--zenoh-lease-ms",
        type=int,
        default=None,
        metavar="MS",
        help=f"link lease: a silent peer is lost after MS (default {DEFAULT_LEASE_MS})",
    )
    g.add_argument(
        "--zenoh-tls-root-ca",
        type=Path,
        default=None,
        metavar="PEM",
        help="transport/link/tls/root_ca_certificate",
    )
    g.add_argument(
        "--zenoh-tls-cert",
        type=Path,
        default=None,
        metavar="PEM",
        help="certificate of this node (listen_certificate and connect_certificate)",
    )
    g.add_argument(
        "--zenoh-tls-key",
        type=Path,
        default=None,
        metavar="PEM",
        help="private key of this node (listen_private_key and connect_private_key)",
    )
    g.add_argument(
        "--zenoh-tls-mtls", action="store_true", help="transport/link/tls/enable_mtls (mutual TLS)"
    )
    g.add_argument("--zenoh-user", default=None, help="transport/auth/usrpwd/user")
    g.add_argument(
        "--zenoh-password-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="file holding the password of --zenoh-user (kept off the command line)",
    )
    g.add_argument(
        "--zenoh-auth-dictionary",
        type=Path,
        default=None,
        metavar="FILE",
        help="transport/auth/usrpwd/dictionary_file (users a listener accepts)",
    )
    g.add_argument(
        "--zenoh-set",
        action="append",
        default=None,
        metavar="KEY=JSON5",
        help="any other Zenoh setting, e.g. transport/unicast/max_links=2 (repeatable)",
    )


def zenoh_config(args: Any) -> zenoh.Config:
    """The :class:`zenoh.Config` described by ``args`` (missing attributes take defaults).

    Raises
    ------
    ValueError
        A malformed ``--zenoh-set`` or an unreadable file (message names the option).
    """
    path = getattr(args, "zenoh_config", None)
    conf = zenoh.Config.from_file(str(path)) if path is not None else zenoh.Config()
    mode = getattr(args, "zenoh_mode", None) or _get(conf, "mode") or "peer"
    multicast = bool(getattr(args, "zenoh_multicast", False))
    _put(conf, "mode", mode)
    if path is None or multicast:
        _put(conf, "scouting/multicast/enabled", multicast)
    if not multicast:
        # the scouting delay only waits for multicast answers; with explicit endpoints it would
        # only make every session open 0.5 s late
        _put(conf, "scouting/delay", 0)
    listen = getattr(args, "zenoh_listen", None)
    if listen is not None:
        _put(conf, "listen/endpoints", list(listen))
    elif path is None and mode == "peer":
        _put(conf, "listen/endpoints", ["tcp/127.0.0.1:0"])
    connect = getattr(args, "zenoh_connect", None)
    if connect is not None:
        _put(conf, "connect/endpoints", list(connect))
    if path is None and mode == "client":
        _put(conf, "connect/timeout_ms", int(CLIENT_CONNECT_TIMEOUT_S * 1000))
    lease = getattr(args, "zenoh_lease_ms", None)
    if lease is not None or path is None:
        _set_lease(conf, int(lease if lease is not None else DEFAULT_LEASE_MS))
    _apply_tls(conf, args)
    _apply_auth(conf, args)
    for item in getattr(args, "zenoh_set", None) or []:
        key, sep, value = str(item).partition("=")
        if not sep or not key:
            raise ValueError(f"--zenoh-set {item!r}: expected KEY=JSON5")
        try:
            conf.insert_json5(key.strip(), value.strip())
        except Exception as exc:  # zenoh raises its own ZError
            raise ValueError(f"--zenoh-set {item!r}: {exc}") from None
    return conf


def peer_config(
    listen: Sequence[str],
    connect: Sequence[str] = (),
    *,
    lease_ms: int = DEFAULT_LEASE_MS,
) -> zenoh.Config:
    """A peer-mode config with explicit endpoints, multicast off (tests, ``companion run``)."""
    ns = argparse.Namespace(
        zenoh_listen=list(listen), zenoh_connect=list(connect), zenoh_lease_ms=lease_ms
    )
    return zenoh_config(ns)


def loopback_mesh(index: int, count: int, base_port: int = 7450) -> tuple[list[str], list[str]]:
    """(listen, connect) endpoints of vehicle ``index`` of ``count`` on loopback.

    Vehicle i listens on ``tcp/127.0.0.1:<base_port + i>`` and connects to every other one,
    so processes may start in any order (Zenoh retries a connect until the peer is up).
    """
    if not 0 <= index < count:
        raise ValueError(f"index {index} outside 0..{count - 1}")
    ends = [f"tcp/127.0.0.1:{base_port + i}" for i in range(count)]
    return [ends[index]], [e for i, e in enumerate(ends) if i != index]


_FOLLOW = [
    "declare_subscriber",
    "declare_queryable",
    "query",
    "liveliness_query",
    "declare_liveliness_subscriber",
]
_SPEAK = ["put", "delete", "reply"]


def team_acl(
    mission: str,
    uavs: Sequence[str],
    sources: Sequence[str] = ("sensor",),
    *,
    by_cert: bool = True,
    by_user: bool = True,
) -> dict[str, Any]:
    """The router's ``access_control`` for a team (module docstring), as a JSON-able dict.

    ``by_cert`` / ``by_user``: name each client by its certificate's common name and/or its
    user name (both: a client must present both, the same id).

    Raises
    ------
    ValueError
        Neither ``by_cert`` nor ``by_user`` (access control needs to know who is who).
    """
    if not (by_cert or by_user):
        raise ValueError("access control needs client certificates or user names")
    root = f"coop/{mission}"
    rules: list[dict[str, Any]] = [
        {"id": "hear", "permission": "allow", "flows": ["egress"],
         "messages": [*_FOLLOW, *_SPEAK, "liveliness_token"], "key_exprs": [f"{root}/**"]},
        {"id": "follow", "permission": "allow", "flows": ["ingress"],
         "messages": _FOLLOW, "key_exprs": [f"{root}/**"]},
        {"id": "report", "permission": "allow", "flows": ["ingress"],
         "messages": _SPEAK, "key_exprs": [f"{root}/threats/*"]},
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for who in [*uavs, *sources]:
        subject: dict[str, Any] = {"id": who}
        if by_cert:
            subject["cert_common_names"] = [who]
        if by_user:
            subject["usernames"] = [who]
        subjects.append(subject)
        granted = ["hear", "follow", "report"]
        if who in uavs:
            rules.append({"id": f"speak-{who}", "permission": "allow", "flows": ["ingress"],
                          "messages": [*_SPEAK, "liveliness_token"],
                          "key_exprs": [f"{root}/**/{who}"]})
            granted.append(f"speak-{who}")
        policies.append({"id": f"as-{who}", "rules": granted, "subjects": [who]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _set_lease(conf: zenoh.Config, lease_ms: int) -> None:
    if lease_ms < 100:
        raise ValueError(f"--zenoh-lease-ms {lease_ms}: at least 100 ms")
    _put(conf, "transport/link/tx/lease", lease_ms)
    _put(conf, "transport/link/tx/keep_alive", _KEEP_ALIVE_PER_LEASE)


def _apply_tls(conf: zenoh.Config, args: Any) -> None:
    ca = getattr(args, "zenoh_tls_root_ca", None)
    cert = getattr(args, "zenoh_tls_cert", None)
    key = getattr(args, "zenoh_tls_key", None)
    if ca is not None:
        _put(conf, "transport/link/tls/root_ca_certificate", str(ca))
    if cert is not None:
        _put(conf, "transport/link/tls/listen_certificate", str(cert))
        _put(conf, "transport/link/tls/connect_certificate", str(cert))
    if key is not None:
        _put(conf, "transport/link/tls/listen_private_key", str(key))
        _put(conf, "transport/link/tls/connect_private_key", str(key))
    if getattr(args, "zenoh_tls_mtls", False):
        _put(conf, "transport/link/tls/enable_mtls", True)


def _apply_auth(conf: zenoh.Config, args: Any) -> None:
    user = getattr(args, "zenoh_user", None)
    pw_file = getattr(args, "zenoh_password_file", None)
    dictionary = getattr(args, "zenoh_auth_dictionary", None)
    if (user is None) != (pw_file is None):
        raise ValueError("--zenoh-user and --zenoh-password-file go together")
    if user is not None and pw_file is not None:
        try:
            password = Path(pw_file).read_text().strip()
        except OSError as exc:
            raise ValueError(f"--zenoh-password-file {pw_file}: {exc}") from None
        _put(conf, "transport/auth/usrpwd/user", str(user))
        _put(conf, "transport/auth/usrpwd/password", password)
    if dictionary is not None:
        _put(conf, "transport/auth/usrpwd/dictionary_file", str(dictionary))


def _put(conf: zenoh.Config, key: str, value: Any) -> None:
    conf.insert_json5(key, json.dumps(value))


def _get(conf: zenoh.Config, key: str) -> Any:
    raw = conf.get_json(key)
    return json.loads(raw) if isinstance(raw, str) else raw
