"""Which autopilot a link speaks for: adopt the one that answers, or the one ``sysid`` picks.

Two test peers (:class:`tests.test_link_peer.PeerAutopilot`) answer on one ``udpin:`` port, as
two autopilots behind one router would; the bundled SITL is started with a non-default
system id.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.cli import build_parser
from companion.link import Flavour, Link, LinkError
from companion.link.identity import Identity
from tests.test_link_peer import ARDUPILOT, HOME, PX4_LOITER, PeerAutopilot, wait

server = pytest.importorskip("sim.server")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@contextmanager
def _two_autopilots_on_one_port() -> Iterator[tuple[str, PeerAutopilot, PeerAutopilot]]:
    port = _free_udp_port()
    to = ("127.0.0.1", port)
    with PeerAutopilot(autopilot=ARDUPILOT, sysid=1, send_to=to) as ardupilot, \
            PeerAutopilot(sysid=2, send_to=to) as px4:
        yield f"udpin:127.0.0.1:{port}", ardupilot, px4


def _heartbeats_from(peer: PeerAutopilot, sysid: int) -> list[object]:
    return [m for _, m in peer.messages(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)
            if (m.get_srcSystem(), m.get_srcComponent()) == (sysid, 191)]


def test_a_link_adopts_the_system_id_of_the_autopilot_it_hears() -> None:
    with PeerAutopilot(sysid=7) as peer, Link.open(peer.url, home=HOME) as link:
        assert link.wait_ready(5.0) is Flavour.PX4
        assert link.sysid == 7 and not link.sysid_pinned
        assert wait(lambda: bool(_heartbeats_from(peer, 7)), 3.0)  # it speaks as system 7
        link.set_mode("loiter")
        assert peer.custom_mode == PX4_LOITER  # and its commands are addressed to 7


def test_two_autopilots_on_one_url_without_a_sysid_is_an_error_naming_both() -> None:
    with _two_autopilots_on_one_port() as (url, _ardupilot, _px4), \
            Link.open(url, home=HOME) as link:
        with pytest.raises(LinkError) as err:
            link.wait_ready(5.0)
        assert str(err.value) == (f"two autopilots answer on {url}: system 1 (ArduPilot) and "
                                  f"system 2 (PX4); pick one with --sysid")


def test_a_sysid_picks_one_of_two_autopilots_on_one_url() -> None:
    with _two_autopilots_on_one_port() as (url, ardupilot, px4), \
            Link.open(url, 2, home=HOME) as link:
        assert link.wait_ready(5.0) is Flavour.PX4
        # ready on system 2's first heartbeat; system 1's may come a moment later (CI)
        heard = {1: Flavour.ARDUPILOT, 2: Flavour.PX4}
        assert wait(lambda: link.heard_autopilots == heard, 3.0), link.heard_autopilots
        link.set_mode("loiter")
        assert px4.custom_mode == PX4_LOITER
        assert ardupilot.mode_altitudes == []  # system 1 was never commanded
        assert link.counters.rx_foreign > 0  # its telemetry is dropped


def test_a_sysid_nobody_answers_to_is_an_error_naming_who_did() -> None:
    heard_only_1 = r"no autopilot system 5 on udpout:127.0.0.1:\d+: heard only system 1 \(PX4\)"
    with PeerAutopilot(sysid=1) as peer, Link.open(peer.url, 5, home=HOME) as link, \
            pytest.raises(LinkError, match=heard_only_1):
        link.wait_ready(3.0)


@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_a_link_adopts_a_sitl_vehicle_started_with_a_non_default_sysid(flavor: str) -> None:
    cfg = server.SitlConfig(vehicles=1, flavor=flavor, base_port=0, tcp_base_port=None,
                            speedup=10.0, base_sysid=42, airborne=True)
    with server.SitlServer(cfg).running() as srv, Link.open(srv.endpoints[0].udp_url) as link:
        assert link.wait_ready(10.0) is Flavour(flavor)
        assert link.sysid == 42
        link.set_mode("loiter")  # addressed to 42, accepted


def _fly_args(*extra: str) -> Any:
    argv = ["fly", "missions/case_study.toml", "--uav", "uav1", "--mavlink", "udpin:0.0.0.0:1",
            *extra]
    return build_parser(argv).parse_args(argv)


def test_companion_fly_adopts_by_default_and_takes_a_sysid_from_1_to_254() -> None:
    assert _fly_args().sysid is None
    assert _fly_args("--sysid", "254").sysid == 254
    for bad in ("0", "255"):
        with pytest.raises(SystemExit) as exit_:
            _fly_args("--sysid", bad)
        assert exit_.value.code == 2


def test_identity_adopts_the_first_autopilot_and_names_three_that_answer() -> None:
    identity = Identity(None, "udpin:0.0.0.0:14550")
    assert identity.hear(3, Flavour.PX4, 10.0) == "adopted" and identity.sysid == 3
    assert not identity.settled(11.0, 1.5) and identity.settled(11.5, 1.5)
    assert identity.hear(3, Flavour.PX4, 11.0) == "known"
    assert identity.problem() is None
    assert identity.hear(1, Flavour.ARDUPILOT, 12.0) == "other"
    identity.hear(2, Flavour.GENERIC, 12.0)
    assert identity.problem() == ("3 autopilots answer on udpin:0.0.0.0:14550: system 1 "
                                  "(ArduPilot), system 2 (generic) and system 3 (PX4); pick one "
                                  "with --sysid")


def test_a_pinned_identity_heard_beside_another_autopilot_is_settled() -> None:
    identity = Identity(2, "tcp:127.0.0.1:5760")
    assert identity.settled(0.0, 1.5)
    assert identity.hear(1, Flavour.ARDUPILOT, 0.0) == "other"
    assert identity.problem() is not None  # only system 1 so far
    identity.hear(2, Flavour.PX4, 0.1)
    assert identity.problem() is None
