"""Parameter reads (PARAM_REQUEST_READ / PARAM_VALUE), autopilot limits and the mission check.

Reads run against the MAVLink peer of :mod:`tests.test_link_peer` on a real UDP socket and
against the bundled SITL; :func:`check_limits` is pure and tested on values.
"""

from __future__ import annotations

import math
import struct
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link import (
    AutopilotLimits,
    Flavour,
    Geodetic,
    LimitsError,
    Link,
    LinkError,
    check_limits,
    read_limits,
    read_params,
)
from companion.link.flavour import decode_param_value
from companion.link.params import turn_rate_limit_rad_s
from companion.mission import Uav
from tests.test_link_peer import ARDUPILOT, PeerAutopilot, open_link

server = pytest.importorskip("sim.server")


def _requests(peer: PeerAutopilot) -> list[tuple[str, int]]:
    return [(m.param_id, m.param_index)
            for _, m in peer.messages(mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ)]


def _uav(**overrides: float) -> Uav:
    fields = {"speed_min_mps": 15.0, "speed_max_mps": 25.0, "turn_rate_max_deg_s": 10.0,
              "altitude_m": 90.0}
    fields.update(overrides)
    return Uav(id="uav1", start_m=(0.0, 0.0), heading_deg=0.0, **fields)


def _limits(**overrides: object) -> AutopilotLimits:
    fields: dict[str, object] = {"flavour": Flavour.ARDUPILOT, "takeoff_alt_m": 50.0,
                                 "airspeed_min_mps": 12.0, "airspeed_max_mps": 25.0,
                                 "roll_limit_deg": 45.0, "loiter_radius_m": 200.0, "sysid": 1}
    fields.update(overrides)
    return AutopilotLimits(**fields)  # type: ignore[arg-type]


# -- reads -------------------------------------------------------------------------------
def test_read_params_returns_what_the_autopilot_has_and_leaves_out_what_it_lacks() -> None:
    with PeerAutopilot(autopilot=ARDUPILOT, params={"AIRSPEED_MIN": 12.0}) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        t0 = time.monotonic()
        got = read_params(link, ["AIRSPEED_MIN", "NO_SUCH_PARAM"], timeout_s=1.5)
        elapsed = time.monotonic() - t0
        assert got == {"AIRSPEED_MIN": 12.0}
        assert elapsed < 2.5  # bounded by its timeout, no hang
        asked = _requests(peer)
        assert asked.count(("NO_SUCH_PARAM", -1)) == 3  # asked again each round
        assert asked.count(("AIRSPEED_MIN", -1)) == 1  # answered at once, not asked again


def test_read_params_asks_again_when_a_request_is_lost() -> None:
    with PeerAutopilot(autopilot=ARDUPILOT, params={"TKOFF_ALT": 50.0}) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        peer.drop_param_requests = 2
        assert read_params(link, ["TKOFF_ALT"], timeout_s=3.0) == {"TKOFF_ALT": 50.0}
        assert _requests(peer).count(("TKOFF_ALT", -1)) == 3


def test_a_16_character_param_id_is_matched_without_a_terminator() -> None:
    name = "ABCDEFGHIJKLMNOP"
    with PeerAutopilot(params={name: 3.5, "ABCDEFGHIJKLMNO": 1.0}) as peer, \
            open_link(peer) as link:
        link.wait_ready(5.0)
        assert read_params(link, [name], timeout_s=1.5) == {name: 3.5}
        with pytest.raises(LinkError, match="1 to 16 characters"):
            read_params(link, [name + "Q"], timeout_s=0.5)


def test_px4_integer_parameters_are_decoded_bytewise_and_ardupilot_ones_as_floats() -> None:
    int_as_float = struct.unpack("<f", struct.pack("<i", 42))[0]
    int32 = mavlink2.MAV_PARAM_TYPE_INT32
    assert decode_param_value(Flavour.PX4, int_as_float, int32) == 42.0
    assert decode_param_value(Flavour.ARDUPILOT, 42.0, int32) == 42.0
    assert decode_param_value(Flavour.PX4, 22.5, mavlink2.MAV_PARAM_TYPE_REAL32) == 22.5


def test_ardupilot_limits_are_read_with_the_new_names_first() -> None:
    params = {"TKOFF_ALT": 50.0, "AIRSPEED_MIN": 12.0, "AIRSPEED_MAX": 25.0,
              "ROLL_LIMIT_DEG": 45.0, "WP_LOITER_RAD": -80.0, "SYSID_THISMAV": 1.0,
              "ARSPD_FBW_MAX": 99.0}
    with PeerAutopilot(autopilot=ARDUPILOT, params=params) as peer, open_link(peer) as link:
        link.wait_ready(5.0)
        limits = read_limits(link, timeout_s=1.5)
        assert (limits.takeoff_alt_m, limits.airspeed_min_mps, limits.airspeed_max_mps,
                limits.roll_limit_deg, limits.loiter_radius_m, limits.sysid) == (
                    50.0, 12.0, 25.0, 45.0, 80.0, 1)
        assert not {"ARSPD_FBW_MIN", "ARSPD_FBW_MAX", "LIM_ROLL_CD"} & {
            n for n, _ in _requests(peer)}  # old names only for what the new ones lack


def test_older_ardupilot_limits_fall_back_to_the_old_names() -> None:
    params = {"ARSPD_FBW_MIN": 11.0, "ARSPD_FBW_MAX": 24.0, "LIM_ROLL_CD": 4500.0}
    with PeerAutopilot(autopilot=ARDUPILOT, params=params) as peer, open_link(peer) as link:
        link.wait_ready(5.0)
        limits = read_limits(link, timeout_s=1.5)
        assert (limits.airspeed_min_mps, limits.airspeed_max_mps) == (11.0, 24.0)
        assert limits.roll_limit_deg == pytest.approx(45.0)  # centidegrees
        assert limits.names["airspeed_max_mps"] == "ARSPD_FBW_MAX"
        assert limits.takeoff_alt_m is None  # not reported: absent, not an error


def test_px4_limits_are_read_with_the_px4_names() -> None:
    params = {"MIS_TAKEOFF_ALT": 40.0, "FW_AIRSPD_MIN": 10.0, "FW_AIRSPD_MAX": 20.0,
              "FW_R_LIM": 50.0, "NAV_LOITER_RAD": 80.0, "MAV_SYS_ID": 1.0}
    with PeerAutopilot(params=params) as peer, open_link(peer) as link:
        link.wait_ready(5.0)
        limits = read_limits(link, timeout_s=1.5)
        assert limits.flavour is Flavour.PX4
        assert (limits.takeoff_alt_m, limits.airspeed_min_mps, limits.airspeed_max_mps,
                limits.roll_limit_deg, limits.loiter_radius_m, limits.sysid) == (
                    40.0, 10.0, 20.0, 50.0, 80.0, 1)


@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_the_bundled_sitl_reports_limits_its_own_vehicle_passes(flavor: str) -> None:
    cfg = server.SitlConfig(vehicles=1, flavor=flavor, base_port=0, tcp_base_port=None,
                            speedup=10.0, base_sysid=3)
    p = server.default_specs(1)[0].params
    uav = _uav(speed_min_mps=p.speed_min_mps, speed_max_mps=p.speed_max_mps,
               turn_rate_max_deg_s=math.degrees(p.turn_rate_max_rad_s),
               altitude_m=p.altitude_m)
    home = Geodetic(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
    with server.SitlServer(cfg).running() as srv, \
            Link.open(srv.endpoints[0].udp_url, home=home) as link:
        link.wait_ready(10.0)
        limits = read_limits(link, timeout_s=2.0)
        assert (limits.airspeed_min_mps, limits.airspeed_max_mps) == (
            pytest.approx(p.speed_min_mps), pytest.approx(p.speed_max_mps))
        assert limits.sysid == 3
        check_limits(limits, uav)  # warnings at most


# -- the mission check -------------------------------------------------------------------
def test_a_mission_speed_above_the_autopilot_airspeed_max_is_an_error_naming_both() -> None:
    with pytest.raises(LimitsError, match=r"mission uav1 speed_max_mps 30 > autopilot "
                                          r"AIRSPEED_MAX 25"):
        check_limits(_limits(), _uav(speed_max_mps=30.0, turn_rate_max_deg_s=5.0))


def test_a_mission_speed_below_the_autopilot_airspeed_min_is_an_error_naming_both() -> None:
    limits = _limits(names={"airspeed_min_mps": "ARSPD_FBW_MIN"})
    with pytest.raises(LimitsError, match=r"mission uav1 speed_min_mps 10 < autopilot "
                                          r"ARSPD_FBW_MIN 12"):
        check_limits(limits, _uav(speed_min_mps=10.0))


def test_a_turn_rate_beyond_the_roll_limit_at_top_speed_is_an_error() -> None:
    omega = turn_rate_limit_rad_s(45.0, 25.0)  # g tan(45 deg) / 25 m/s = 22.5 deg/s
    assert math.degrees(omega) == pytest.approx(22.48, abs=0.01)
    with pytest.raises(LimitsError, match=r"turn_rate_max_deg_s 23 > 22.48 deg/s, what "
                                          r"autopilot ROLL_LIMIT_DEG 45 deg allows at "
                                          r"speed_max_mps 25"):
        check_limits(_limits(), _uav(turn_rate_max_deg_s=23.0))
    assert check_limits(_limits(), _uav(turn_rate_max_deg_s=22.0)) == []


def test_limits_the_autopilot_did_not_report_are_warnings_not_errors() -> None:
    warnings = check_limits(AutopilotLimits(flavour=Flavour.PX4), _uav())
    assert len(warnings) == 3
    assert any("FW_AIRSPD_MAX" in w and "not checked" in w for w in warnings)
    assert any("FW_R_LIM" in w for w in warnings)


def test_a_takeoff_altitude_above_the_mission_altitude_is_a_warning() -> None:
    warnings = check_limits(_limits(takeoff_alt_m=120.0), _uav(altitude_m=90.0))
    assert warnings == ["autopilot TKOFF_ALT 120 m > mission uav1 altitude_m 90: the take-off "
                        "climbs above the mission altitude, then descends to it"]


def test_every_hard_error_is_named_at_once() -> None:
    with pytest.raises(LimitsError) as err:
        check_limits(_limits(), _uav(speed_min_mps=10.0, speed_max_mps=30.0,
                                     turn_rate_max_deg_s=40.0))
    assert str(err.value).count(";") == 2
