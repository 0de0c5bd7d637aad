"""Key space, wire messages and Zenoh configuration of companion.comms (no network)."""

from __future__ import annotations

import argparse
import json

import msgspec
import pytest

from companion.comms import (
    WIRE_VERSION,
    AssignmentDigest,
    CostsMsg,
    DropReason,
    KeyKind,
    PoseMsg,
    StateMsg,
    TeamKeys,
    WireCodec,
    add_zenoh_arguments,
    parse_key,
    zenoh_config,
)
from companion.comms.messages import (
    CoordinationMsg,
    DecodeError,
    ThreatReport,
    TotDigest,
    digest_of,
    key_check,
)

HEAD = {"version": WIRE_VERSION, "mission": "m1", "uav": "u1"}
WIRE = WireCodec("m1", ["u0", "u1", "u2"])
KEYS = TeamKeys("m1")


def _conf_json(conf, key):
    raw = conf.get_json(key)
    return json.loads(raw) if isinstance(raw, str) else raw


@pytest.mark.parametrize(
    ("key", "kind", "fields"),
    [
        (TeamKeys("m1").alive("u1"), KeyKind.ALIVE, {"uav": "u1"}),
        (TeamKeys("m1").threat("p7"), KeyKind.THREAT, {"report_id": "p7"}),
        (TeamKeys("m1").costs(3, "u1"), KeyKind.COSTS, {"uav": "u1", "epoch": 3}),
        (TeamKeys("m1").assignment(3, "u1"), KeyKind.ASSIGNMENT, {"uav": "u1", "epoch": 3}),
        (TeamKeys("m1").cf(4, "T2", "u1"), KeyKind.CF, {"uav": "u1", "epoch": 4, "target": "T2"}),
        (TeamKeys("m1").tot(4, "T2", "u1"), KeyKind.TOT, {"uav": "u1", "epoch": 4, "target": "T2"}),
        (TeamKeys("m1").state("u1"), KeyKind.STATE, {"uav": "u1"}),
        (TeamKeys("m1").pose("u1"), KeyKind.POSE, {"uav": "u1"}),
    ],
)
def test_every_built_key_parses_back_to_its_parts(key, kind, fields):
    parsed = parse_key(key)
    assert parsed is not None and parsed.kind is kind and parsed.mission == "m1"
    for name, value in fields.items():
        assert getattr(parsed, name) == value


def test_keys_follow_the_design_key_space():
    k = TeamKeys("case_study")
    assert k.alive("uav1") == "coop/case_study/alive/uav1"
    assert k.costs(2, "uav1") == "coop/case_study/epoch/2/costs/uav1"
    assert k.cf(2, "T1", "uav1") == "coop/case_study/epoch/2/cf/T1/uav1"
    assert k.cf(2, "T1") == "coop/case_study/epoch/2/cf/T1/*"


@pytest.mark.parametrize(
    "key",
    ["coop/m1", "other/m1/alive/u1", "coop/m1/epoch/x/costs/u1", "coop/m1/epoch/1/costs",
     "coop/m1/epoch/1/cf/u1", "coop/m1/alive/u1/extra", "coop/m1/unknown/u1", ""],
)
def test_keys_outside_the_space_parse_to_none(key):
    assert parse_key(key) is None


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", " a"])
def test_ids_that_are_not_one_key_chunk_are_refused(bad):
    with pytest.raises(ValueError, match="key chunk"):
        TeamKeys("m1").alive(bad)


DIGEST = digest_of("x")
RAW = msgspec.Raw(msgspec.msgpack.encode({"x": [1.5, 2.5]}))
MESSAGES = [
    (KEYS.costs(1, "u1"), CostsMsg(**HEAD, epoch=1, table=RAW)),
    (KEYS.assignment(2, "u1"), AssignmentDigest(
        **HEAD, epoch=2, round=1, final=True, members=["u1", "u2"], digest=DIGEST)),
    (KEYS.cf(2, "T1", "u1"), CoordinationMsg(
        **HEAD, epoch=2, target="T1", round=0, final=False, members=["u0", "u1"],
        digest=DIGEST, cf=RAW)),
    (KEYS.cf(2, "T1", "u1"), CoordinationMsg(
        **HEAD, epoch=2, target="T1", round=0, final=True, members=["u1"], digest=DIGEST,
        cf=None)),
    (KEYS.tot(3, "T2", "u1"), TotDigest(
        **HEAD, epoch=3, target="T2", round=0, final=False, members=["u1"], digest=DIGEST)),
    (KEYS.threat("p1"), ThreatReport(
        **{**HEAD, "uav": "sensor"}, report_id="p1", east_m=1.0, north_m=-2.0,
        lethal_radius_m=500.0, detect_radius_m=2000.0, t_s=3.5)),
    (KEYS.pose("u1"), PoseMsg(**HEAD, t_s=1.5, epoch=4, east_m=-3.0, north_m=2.5,
                              heading_rad=0.25, speed_mps=None)),
    (KEYS.state("u1"), StateMsg(**HEAD, t_s=1.0, epoch=4, phase="flying", east_m=1.5,
                                visited={"T1": 2.0})),
]  # fmt: skip


@pytest.mark.parametrize(("key", "msg"), MESSAGES)
def test_messages_round_trip_taking_their_identity_from_the_key(key, msg):
    assert WIRE.decode(key, WIRE.encode(key, msg)) == msg


def test_a_message_body_names_neither_mission_nor_sender_nor_epoch():
    key, msg = MESSAGES[1]
    data = WIRE.encode(key, msg)
    assert b"m1" not in data and b"u1" not in data and len(data) < 25


@pytest.mark.parametrize(
    ("key", "data", "reason"),
    [
        (KEYS.state("u1"), b"\x00\xff garbage", DropReason.MALFORMED),
        # the first wire format (maps with field names), and a future one
        (KEYS.state("u1"), msgspec.msgpack.encode({**{**HEAD, "version": 1}, "type": "state",
                                                   "t_s": 0.0, "epoch": 0}),
         DropReason.BAD_VERSION),
        (KEYS.state("u1"), msgspec.msgpack.encode([6, 99, 0]), DropReason.BAD_VERSION),
        # a body published under another mission's, vehicle's, epoch's or target's key
        (KEYS.state("u1"), WIRE.encode(TeamKeys("m2").state("u1"), MESSAGES[-1][1]),
         DropReason.KEY_MISMATCH),
        (KEYS.state("u2"), WIRE.encode(KEYS.state("u1"), MESSAGES[-1][1]),
         DropReason.KEY_MISMATCH),
        (KEYS.assignment(3, "u1"), WIRE.encode(*MESSAGES[1]), DropReason.KEY_MISMATCH),
        (KEYS.cf(2, "T9", "u1"), WIRE.encode(*MESSAGES[2]), DropReason.KEY_MISMATCH),
        (KEYS.costs(1, "u1"), WIRE.encode(*MESSAGES[1]), DropReason.KEY_MISMATCH),
        (KEYS.state("u1"), WIRE.encode(*MESSAGES[-2]), DropReason.KEY_MISMATCH),  # a pose
        # wrong arity, types, digest length, a member beyond the roster, an unknown kind
        (KEYS.state("u1"), WIRE.encode(*MESSAGES[-1])[:-1], DropReason.MALFORMED),
        (KEYS.state("u1"), WIRE.encode(*MESSAGES[-1]) + b"\x01", DropReason.MALFORMED),
        (KEYS.assignment(2, "u1"),
         msgspec.msgpack.encode([2, WIRE_VERSION, 0, 0, False, 1, b"\x00" * 7]),
         DropReason.MALFORMED),
        (KEYS.assignment(2, "u1"),
         msgspec.msgpack.encode([2, WIRE_VERSION, key_check(KEYS.assignment(2, "u1")), 0,
                                 False, 8, b"\x00" * 8]),
         DropReason.MALFORMED),
        (KEYS.state("u1"), msgspec.msgpack.encode([9, WIRE_VERSION, 0]), DropReason.MALFORMED),
        (KEYS.state("u1"), msgspec.msgpack.encode([6, WIRE_VERSION, 0, "x", 0, "", None, None,
                                                   None, None, None, None, {}]),
         DropReason.MALFORMED),
    ],
)  # fmt: skip
def test_decode_classifies_what_it_rejects(key, data, reason):
    with pytest.raises(DecodeError) as info:
        WIRE.decode(key, data)
    assert info.value.reason is reason


def test_digests_are_64_bits():
    assert len(bytes.fromhex(digest_of("assignment", 1, {}))) == 8


def test_digest_does_not_depend_on_map_order():
    a = digest_of("assignment", 1, {"u1": "T1", "u2": None})
    b = digest_of("assignment", 1, {"u2": None, "u1": "T1"})
    assert a == b != digest_of("assignment", 1, {"u1": "T2", "u2": None})


def test_default_config_is_a_loopback_peer_without_multicast_and_with_a_short_lease():
    conf = zenoh_config(argparse.Namespace())
    assert _conf_json(conf, "mode") == "peer"
    assert _conf_json(conf, "scouting/multicast/enabled") is False
    assert _conf_json(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _conf_json(conf, "transport/link/tx/lease") == 2000


def test_command_line_options_reach_the_zenoh_config(tmp_path):
    pw = tmp_path / "pw"
    pw.write_text("s3cret\n")
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    args = parser.parse_args([
        "--zenoh-connect", "tls/10.0.0.1:7447", "--zenoh-listen", "tcp/127.0.0.1:7451",
        "--zenoh-tls-root-ca", "/ca.pem", "--zenoh-user", "uav1", "--zenoh-password-file",
        str(pw), "--zenoh-lease-ms", "1500", "--zenoh-set", "transport/unicast/max_links=2",
    ])
    conf = zenoh_config(args)
    assert _conf_json(conf, "connect/endpoints") == ["tls/10.0.0.1:7447"]
    assert _conf_json(conf, "listen/endpoints") == ["tcp/127.0.0.1:7451"]
    assert _conf_json(conf, "transport/link/tls/root_ca_certificate") == "/ca.pem"
    assert _conf_json(conf, "transport/auth/usrpwd/user") == "uav1"
    assert _conf_json(conf, "transport/auth/usrpwd/password") == "s3cret"
    assert _conf_json(conf, "transport/link/tx/lease") == 1500
    assert _conf_json(conf, "transport/unicast/max_links") == 2


def test_config_file_comes_first_and_options_override_it(tmp_path):
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:9999"] } }')
    conf = zenoh_config(argparse.Namespace(zenoh_config=path, zenoh_lease_ms=1000))
    assert _conf_json(conf, "connect/endpoints") == ["tcp/127.0.0.1:9999"]
    assert _conf_json(conf, "transport/link/tx/lease") == 1000


def test_a_malformed_override_names_the_option():
    with pytest.raises(ValueError, match="--zenoh-set"):
        zenoh_config(argparse.Namespace(zenoh_set=["no-equals-sign"]))

