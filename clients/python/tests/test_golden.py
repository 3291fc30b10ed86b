"""The Rust wire crate's golden byte vectors (crates/wire/tests/golden.rs, WIRE_VERSION 6), decoded here,
with the values the Rust test encodes; and the two lines of README's `navstack echo` example."""

import json

import pytest

from navstack_client import (
    WIRE_VERSION,
    AcousticFrame,
    BeaconCommand,
    BeaconPing,
    DeadReckoning,
    ErrorReport,
    Estimate,
    Grant,
    Header,
    ModelEllipse,
    NavFix,
    NodeStatus,
    Origin,
    PlannedPath,
    PlannerState,
    RangeRequest,
    Ready,
    Reception,
    Stop,
    Transmit,
    Truth,
    TwoWayRange,
    decode,
    decode_frame,
    to_json,
)

# Copied from crates/wire/tests/golden.rs.
GOLDEN_PING = "060000cf0580e3bae41af2c001896aac0203"
GOLDEN_RANGE_REQUEST = "06020200cf05"
GOLDEN_TWO_WAY_RANGE = "06030200cf05cecacfc401"
GOLDEN_REPORT = "060102ac0280bcc1960b9f8d0680dc0b649c03808001"
GOLDEN_TRANSMIT = "068080c58bc6d101cf050103010002"
GOLDEN_RECEPTION = "068080c58bc6d101cf050080beeddbc5d10103010002"
GOLDEN_DR = "068080c58bc6d101cf050000000000002440000000000000f83f000000000000d0bf"
GOLDEN_NAVFIX = "068080c58bc6d101cf05000000000000594000000000000004c0000000000000e03f"
GOLDEN_COMMAND = "068080c58bc6d101cf05cf05666666666666e6bf000000000000f83f"
GOLDEN_TRUTH = "068080c58bc6d101cf05000000000000f03f00000000000000400000000000000000000000000000f8bf"
GOLDEN_ESTIMATE = "068080c58bc6d101cf0500000000000024400000000000003440000000000000f03f000000000000e03f0000000000001040bc0503"
GOLDEN_PLANNER_STATE = "068080c58bc6d101cf05cf05000000000000000001010461757631000000000000f03f0000000000000c40000000000000f0bf"
GOLDEN_PLANNED_PATH = "068080c58bc6d101cf05000000000000244002000000000000594000000000000059400000000000c05c40000000000000594001666666666666e6bf"
GOLDEN_GRANT = "060380d88ee16f011261636f75737469632f74782f626561636f6e03010000"
GOLDEN_GRANT_AHEAD = "0600000001018084d6d1a701011b6e6176737461636b2f6d2f61636f75737469632f72782f61757631"
GOLDEN_READY = "0609776f726c642d73696d030180a0be81950100edfd0300000080d88ee16f"
GOLDEN_READY_JOINED = "060161ffffffffffffffffff01000000011b6e6176737461636b2f6d2f61636f75737469632f72782f61757631010000"
GOLDEN_READY_PASSIVE = "060170ffffffffffffffffff010000000204612f727805612f6e6176000104612f727800"
GOLDEN_STOP = "060104646f6e65802dedfd03"
GOLDEN_ORIGIN = "060e6c6f63616c697a65722d61757631ef9bafcdf8acd19101ac02"
GOLDEN_STATUS = "068080c58bc6d101cf05016107e80701016b0301"

HEADER = Header(t_ns=7_200_000_000_000, seq=719)

CASES = [
    (
        AcousticFrame,
        GOLDEN_PING,
        AcousticFrame(BeaconPing(0, 719, 7_190_000_000, (12_345, -6_789), (150, -2))),
    ),
    (AcousticFrame, GOLDEN_RANGE_REQUEST, AcousticFrame(RangeRequest(2, 0, 719))),
    (AcousticFrame, GOLDEN_TWO_WAY_RANGE, AcousticFrame(TwoWayRange(2, 0, 719, 412_345_678))),
    (
        AcousticFrame,
        GOLDEN_REPORT,
        AcousticFrame(ErrorReport(2, 300, 3_000_000_000, (-50_000, 96_000), 100, 412, 16_384)),
    ),
    (Transmit, GOLDEN_TRANSMIT, Transmit(HEADER, 1, bytes([1, 0, 2]))),
    (Reception, GOLDEN_RECEPTION, Reception(HEADER, 0, 7_199_900_000_000, bytes([1, 0, 2]))),
    (DeadReckoning, GOLDEN_DR, DeadReckoning(HEADER, 10.0, (1.5, -0.25))),
    (NavFix, GOLDEN_NAVFIX, NavFix(HEADER, (100.0, -2.5), 0.5)),
    (BeaconCommand, GOLDEN_COMMAND, BeaconCommand(HEADER, 719, -0.7, 1.5)),
    (Truth, GOLDEN_TRUTH, Truth(HEADER, (1.0, 2.0), (0.0, -1.5))),
    (Estimate, GOLDEN_ESTIMATE, Estimate(HEADER, (10.0, 20.0), (1.0, 0.5, 4.0), 700, 3)),
    (
        PlannerState,
        GOLDEN_PLANNER_STATE,
        PlannerState(HEADER, 719, 0.0, True, (ModelEllipse("auv1", 1.0, 3.5, -1.0),)),
    ),
    (
        PlannedPath,
        GOLDEN_PLANNED_PATH,
        PlannedPath(HEADER, 10.0, ((100.0, 100.0), (115.0, 100.0)), (-0.7,)),
    ),
    (Grant, GOLDEN_GRANT, Grant(3, 30_000_000_000, (("acoustic/tx/beacon", 3),), True, None, ())),
    (
        Grant,
        GOLDEN_GRANT_AHEAD,
        Grant(0, 0, (), True, 45_000_000_000, ("navstack/m/acoustic/rx/auv1",)),
    ),
    (
        Ready,
        GOLDEN_READY,
        Ready("world-sim", 3, 40_000_000_000, (), 0xFEED, (), False, (), 30_000_000_000),
    ),
    (
        Ready,
        GOLDEN_READY_JOINED,
        Ready("a", Ready.JOINED, None, (), 0, ("navstack/m/acoustic/rx/auv1",), True, (), 0),
    ),
    (
        Ready,
        GOLDEN_READY_PASSIVE,
        Ready("p", Ready.JOINED, None, (), 0, ("a/rx", "a/nav"), False, ("a/rx",), 0),
    ),
    (Stop, GOLDEN_STOP, Stop(True, "done", 5760, 0xFEED)),
    (Origin, GOLDEN_ORIGIN, Origin("localizer-auv1", 0x0123_4567_89AB_CDEF, 300)),
    (NodeStatus, GOLDEN_STATUS, NodeStatus(HEADER, "a", 7, 1000, (("k", 3),), True)),
]


def test_the_version_is_the_rust_crates():
    assert WIRE_VERSION == 6


@pytest.mark.parametrize("cls,golden,expected", CASES, ids=[f"{c[0].NAME}-{i}" for i, c in enumerate(CASES)])
def test_golden_vectors_decode_to_the_rust_values(cls, golden, expected):
    assert decode(cls, bytes.fromhex(golden)) == expected


def test_golden_json_forms_are_serdes():
    ping = decode_frame(bytes.fromhex(GOLDEN_PING))
    assert ping.json() == {
        "Ping": {
            "beacon": 0,
            "seq": 719,
            "tx_time_us": 7_190_000_000,
            "position_cm": [12_345, -6_789],
            "velocity_cm_s": [150, -2],
        }
    }
    assert decode_frame(bytes.fromhex(GOLDEN_TWO_WAY_RANGE)).json() == {
        "Range": {"auv": 2, "beacon": 0, "ping_seq": 719, "travel_time_ns": 412_345_678}
    }
    assert decode_frame(bytes.fromhex(GOLDEN_RANGE_REQUEST)).json() == {
        "RangeRequest": {"auv": 2, "beacon": 0, "ping_seq": 719}
    }
    ready = decode(Ready, bytes.fromhex(GOLDEN_READY_JOINED))
    assert to_json(ready) == {
        "member": "a",
        "step": 18446744073709551615,
        "next_event_ns": None,
        "published": [],
        "digest": 0,
        "subscriptions": ["navstack/m/acoustic/rx/auv1"],
        "sink": True,
        "passive": [],
        "t_ns": 0,
    }
    grant = decode(Grant, bytes.fromhex(GOLDEN_GRANT))
    assert to_json(grant)["expect"] == [["acoustic/tx/beacon", 3]]
    tx = decode(Transmit, bytes.fromhex(GOLDEN_TRANSMIT))
    # The frame [1, 0, 2] is version 1: shown in hex, with why it does not decode.
    assert tx.json() == {
        "header": {"t_ns": 7_200_000_000_000, "seq": 719},
        "from": 1,
        "frame_hex": "010002",
        "frame": None,
        "frame_error": "AcousticFrame: wire version 1, but this build speaks version 6",
    }


# README, "navstack echo": the two example lines, as Rust printed them.
README_RECEPTION_LINE = '{"key":"navstack/default/acoustic/rx/auv1","type":"Reception","t_ns":20100064516,"seq":2,"origin":{"sender":"acoustic-channel-emulator","incarnation":6503466944321294223,"seq":2},"msg":{"arrival_ns":20100064516,"frame":{"Ping":{"beacon":0,"position_cm":[11402,12445],"seq":2,"tx_time_us":20000000,"velocity_cm_s":[-76,129]}},"frame_error":null,"frame_hex":"0600000280dac40994b201bac20197018202","from":0,"header":{"seq":2,"t_ns":20100064516}},"error":null,"payload_hex":null,"missed_before":0,"duplicate":false}'


def test_the_readmes_real_frame_decodes_as_echo_showed_it():
    line = json.loads(README_RECEPTION_LINE)
    frame = decode_frame(bytes.fromhex(line["msg"]["frame_hex"]))
    assert frame.json() == line["msg"]["frame"]
    assert frame.value == BeaconPing(0, 2, 20_000_000, (11402, 12445), (-76, 129))


# The sealed vectors of crates/wire/tests/golden.rs (`sealed_frames`): key 00 01 … 1f, the ping sealed by
# address 0, the report by address 2.
GOLDEN_SEALED_PING = "060000cf0580e3bae41af2c001896aac02031a8a541dedf08fef"
GOLDEN_SEALED_REPORT = "060102ac0280bcc1960b9f8d0680dc0b649c03808001d889293479d16227"


def test_sealed_frames_decode_as_the_frame_and_their_tags_check():
    from navstack_client.messages import decode_frame, frame_tag_ok

    key = bytes(range(32))
    for sender, plain, sealed in [(0, GOLDEN_PING, GOLDEN_SEALED_PING), (2, GOLDEN_REPORT, GOLDEN_SEALED_REPORT)]:
        sealed_bytes = bytes.fromhex(sealed)
        assert decode_frame(sealed_bytes) == decode_frame(bytes.fromhex(plain))
        assert frame_tag_ok(key, sender, sealed_bytes)
        assert not frame_tag_ok(key, sender + 1, sealed_bytes)
        altered = bytearray(sealed_bytes)
        altered[3] ^= 1
        assert not frame_tag_ok(key, sender, bytes(altered))
