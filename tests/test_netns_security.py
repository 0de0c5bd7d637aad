"""A secured team on separate hosts: mutual TLS, passwords and the router's access control.

Two vehicles (``uav1``, ``uav2``) and an intruder's host, each in its own network namespace,
are clients of ``companion router`` in the ground station's (keys made at test time by
``tools/make_keys.py``). The intruders: a certificate signed by another CA, a stolen
certificate with a wrong password, and a vehicle (uav1's own credentials) publishing a state
under uav2's key. What the router refused is read from its ``router.json``.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest

from companion.mission import load_mission
from companion.run.netns import Topology
from tests.conftest import MISSIONS, ROOT, load_tool
from tests.netns import (
    make_topology,  # noqa: F401 -- a fixture
    needs_netns,
    python_in,
    start_router,
    stop,
    unique_prefix,
)

pytestmark = [needs_netns]

MISSION = MISSIONS / "small_plane.toml"
NAME = load_mission(MISSION).name
UAVS = "uav1,uav2"
FORGE_UAV2 = ("--forge-as", "uav2", "--no-state")  # publish only a state claiming to be uav2
# a refused client tries again until its connect timeout (a vehicle's: 60 s); these give up
# after 3 s, two or three refusals
IMPATIENT = ("--zenoh-set", "connect/timeout_ms=3000")


def _tls_client(keys: Path, who: str, *, ca: Path | None = None, password: str | None = None
                ) -> list[str]:
    pw = keys / f"{who}.pw"
    if password is not None:
        pw = keys / f"{who}.wrong.pw"
        pw.write_text(password)
    return [
        "--zenoh-mode", "client", "--zenoh-connect", f"tls/{Topology.router_ip}:7447",
        "--zenoh-tls-root-ca", str(ca or keys / "ca.pem"),
        "--zenoh-tls-cert", str(keys / f"{who}.pem"), "--zenoh-tls-key", str(keys / f"{who}.key"),
        "--zenoh-tls-mtls", "--zenoh-user", who, "--zenoh-password-file", str(pw),
    ]


def _peer(topo: Topology, host: str, uav: str, out: Path, zenoh: list[str], *extra: str
          ) -> subprocess.Popen[str]:
    return subprocess.Popen(
        python_in(topo.namespace(host), "tests/netns_peer.py", NAME, uav, "--uavs", UAVS,
                  "--out", str(out), *extra, *zenoh),
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True,
    )


def _run_team(topo: Topology, out: Path, member_zenoh: dict[str, list[str]],
              intruders: dict[str, tuple[str, list[str], tuple[str, ...]]]) -> dict[str, Any]:
    """Both members for 8 s and the intruders meanwhile; every peer's JSON and exit code."""
    procs = {
        uav: _peer(topo, uav, uav, out / f"{uav}.json", z, "--seconds", "8")
        for uav, z in member_zenoh.items()
    }
    for name, (uav, zenoh, extra) in intruders.items():
        procs[name] = _peer(topo, "x", uav, out / f"{name}.json", zenoh,
                            "--phase", "intruder", "--seconds", "4", *extra)
    codes = {name: p.wait(timeout=120) for name, p in procs.items()}
    return {name: {"code": codes[name], **json.loads((out / f"{name}.json").read_text())}
            for name in procs}


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    make_keys = load_tool("tools/make_keys.py").make_keys
    base = tmp_path_factory.mktemp("secured")
    keys = make_keys(base / "keys", ["uav1", "uav2", "sensor"], router_ips=[Topology.router_ip])
    evil = make_keys(base / "evil", ["uav1"], router_ips=[Topology.router_ip])
    topo = Topology.create(unique_prefix(), ["uav1", "uav2", "x"])
    router = None
    try:
        router = start_router(
            topo, base / "router", "--mission", str(MISSION),
            "--zenoh-listen", "tls/0.0.0.0:7447", "--zenoh-tls-root-ca", str(keys / "ca.pem"),
            "--zenoh-tls-cert", str(keys / "router.pem"), "--zenoh-tls-key",
            str(keys / "router.key"), "--zenoh-tls-mtls",
            "--zenoh-auth-dictionary", str(keys / "users.txt"),
        )
        peers = _run_team(
            topo, base,
            {u: _tls_client(keys, u) for u in ("uav1", "uav2")},
            {
                # the real uav1's password, a certificate the team's CA never signed
                "other_ca": ("uav1", [*_tls_client(evil, "uav1", ca=keys / "ca.pem",
                                                   password=(keys / "uav1.pw").read_text()),
                                      *IMPATIENT], ()),
                # the real uav1's certificate, a guessed password
                "bad_password": ("uav1", [*_tls_client(keys, "uav1", password="guess"),
                                          *IMPATIENT], ()),
                # the real uav1 (its certificate and password) speaking as uav2
                "impersonator": ("uav1", _tls_client(keys, "uav1"), FORGE_UAV2),
            },
        )
    finally:
        code = stop(router) if router is not None else None
        topo.destroy()
    router_doc = json.loads((base / "router" / "router.json").read_text())
    return {"peers": peers, "router": router_doc, "router_code": code}


def _phases(peers: dict[str, Any], listener: str, sender: str) -> set[str]:
    return set(peers[listener]["heard"].get(sender, []))


def test_members_hear_each_other_through_the_router_over_mutual_tls_and_passwords(
    secured: dict[str, Any],
) -> None:
    peers = secured["peers"]
    assert peers["uav1"]["opened"] and peers["uav2"]["opened"], peers
    assert "member" in _phases(peers, "uav1", "uav2")
    assert "member" in _phases(peers, "uav2", "uav1")
    assert peers["uav1"]["members"] == ["uav1", "uav2"] == peers["uav2"]["members"]
    accepted = {a["common_name"] for a in secured["router"]["accepted"]}
    assert {"uav1", "uav2"} <= accepted
    assert secured["router_code"] == 0


def test_a_certificate_the_teams_ca_did_not_sign_is_refused(secured: dict[str, Any]) -> None:
    peers, router = secured["peers"], secured["router"]
    assert peers["other_ca"]["code"] == 3 and not peers["other_ca"]["opened"]
    assert router["refused_counts"].get("tls", 0) >= 1, router
    assert any(r["kind"] == "tls" and "certificate" in r["detail"] for r in router["refused"])


def test_a_wrong_password_is_refused_even_with_a_valid_certificate(
    secured: dict[str, Any],
) -> None:
    peers, router = secured["peers"], secured["router"]
    assert peers["bad_password"]["code"] == 3 and not peers["bad_password"]["opened"]
    refused = [r for r in router["refused"] if r["kind"] == "password"]
    # attributed to the TLS link accepted last before it (Zenoh's line names none): the bad
    # password's own (uav1's certificate) or, on a busy host where another client's TLS link
    # was accepted in between, that one's: always a link the router accepted
    assert refused, router
    accepted = {a["common_name"] for a in router["accepted"]}
    assert all(r["common_name"] in accepted for r in refused), router


def test_no_message_of_a_refused_client_reaches_the_team(secured: dict[str, Any]) -> None:
    peers = secured["peers"]
    for listener in ("uav1", "uav2"):
        heard = {p for phases in peers[listener]["heard"].values() for p in phases}
        assert "intruder" not in heard, peers[listener]
        assert "forged" not in heard, peers[listener]
        assert peers[listener]["drops"] == {}, peers[listener]


def test_a_vehicle_cannot_publish_under_another_vehicles_key(secured: dict[str, Any]) -> None:
    peers, router = secured["peers"], secured["router"]
    assert peers["impersonator"]["opened"]  # legitimate credentials: the session is accepted
    assert "forged" not in _phases(peers, "uav1", "uav2")  # uav1 would take it as uav2's
    denied = [r for r in router["refused"] if r["kind"] == "acl"]
    assert any(r["key"] == f"coop/{NAME}/state/uav2" and "CertCommonName(uav1)" in r["subject"]
               and r["message"].startswith("Put") for r in denied), router


def test_without_access_control_the_forgery_would_reach_the_team(
    tmp_path: Path, make_topology: Any  # noqa: F811
) -> None:
    # the control of the test above: the same forger through a router with no ACL
    topo = make_topology(["uav1", "uav2", "x"])
    router = start_router(topo, tmp_path / "router", "--zenoh-listen", "tcp/0.0.0.0:7447")
    try:
        plain = ["--zenoh-mode", "client", "--zenoh-connect", f"tcp/{topo.router_ip}:7447"]
        peers = _run_team(topo, tmp_path, {"uav1": plain, "uav2": plain},
                          {"impersonator": ("uav1", plain, FORGE_UAV2)})
    finally:
        stop(router)
    assert "forged" in _phases(peers, "uav1", "uav2")
