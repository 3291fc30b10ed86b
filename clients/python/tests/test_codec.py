"""The codec gate's refusals (version, truncation, trailing bytes, bad values), the postcard reader's
integer rules, the key parser, echo's lines and the tally."""

import json

import pytest

from navstack_client import (
    BeaconPing,
    DecodeError,
    EmptyPayload,
    Estimate,
    LinkState,
    MalformedBody,
    ModemCounters,
    ModemLink,
    Origin,
    PlannerState,
    Reader,
    Tally,
    TrailingBytes,
    VersionMismatch,
    decode,
    decode_frame,
    decode_json,
    dumps,
    line_of,
)
from navstack_client import keys
from navstack_client.jsonl import SeqWindow, format_f64, MAX_JUMP, SEQ_WINDOW
from navstack_client.postcard import PostcardError

import wire_writer as w
from test_golden import GOLDEN_ESTIMATE, GOLDEN_PING, GOLDEN_PLANNER_STATE, README_RECEPTION_LINE


def test_another_version_is_refused_naming_both():
    data = bytearray.fromhex(GOLDEN_ESTIMATE)
    data[0] = 3
    with pytest.raises(VersionMismatch) as e:
        decode(Estimate, bytes(data))
    assert str(e.value) == f"Estimate: wire version 3, but this build speaks version {w.VERSION}"
    assert (e.value.found, e.value.expected) == (3, w.VERSION)


def test_trailing_bytes_are_refused_with_their_count():
    with pytest.raises(TrailingBytes) as e:
        decode(Estimate, bytes.fromhex(GOLDEN_ESTIMATE) + b"\x00\x01")
    assert str(e.value) == "Estimate: 2 trailing byte(s) after the message"


def test_empty_and_truncated_payloads_are_refused():
    with pytest.raises(EmptyPayload) as e:
        decode(Estimate, b"")
    assert str(e.value) == "Estimate: empty payload (expected a version byte, then the message)"
    full = bytes.fromhex(GOLDEN_ESTIMATE)
    for n in range(1, len(full)):
        with pytest.raises(MalformedBody) as e:
            decode(Estimate, full[:n])
        assert str(e.value) == "Estimate: malformed body: Hit the end of buffer, expected more data"


def test_bad_bool_option_variant_varint_and_utf8_are_named_as_postcard_names_them():
    state = bytearray.fromhex(GOLDEN_PLANNER_STATE)
    # header (9 + 2 bytes), step (2), turn (8), then `feasible`.
    assert state[1 + 11 + 8] == 1
    state[1 + 11 + 8] = 2
    with pytest.raises(MalformedBody, match="Found a bool that wasn't 0 or 1"):
        decode(PlannerState, bytes(state))
    # Ready's next_event_ns is an Option: a tag of 2 is neither.
    ready = w.message(w.string("m"), w.varint(3), b"\x02")
    from navstack_client import Ready

    with pytest.raises(MalformedBody, match="Found an Option discriminant that wasn't 0 or 1"):
        decode(Ready, ready)
    # AcousticFrame has 4 variants: index 4 is no frame.
    with pytest.raises(MalformedBody) as e:
        decode_frame(bytes([w.VERSION, 4, 0, 0]))
    assert str(e.value) == "AcousticFrame: malformed body: Serde Deserialization Error"
    # A u16 varint of 3 bytes whose last byte holds more than 2 bits: too big for a u16.
    with pytest.raises(MalformedBody, match="Found a varint that didn't terminate"):
        decode_frame(bytes([w.VERSION, 0, 0, 0xFF, 0xFF, 0x04]))
    # An origin whose sender is not UTF-8.
    with pytest.raises(MalformedBody, match="Tried to parse invalid utf-8"):
        decode(Origin, bytes([w.VERSION, 1, 0xFF, 0, 0]))


def test_integers_follow_postcard_u8_raw_varints_zigzag():
    # u8 is a raw byte even above 127, where a varint would take two.
    ping = decode_frame(w.message(w.varint(0), w.u8(200), w.varint(65535), w.varint(2**64 - 1),
                                  w.zigzag(-(2**31), 32), w.zigzag(2**31 - 1, 32),
                                  w.zigzag(-(2**15), 16), w.zigzag(2**15 - 1, 16)))
    assert ping.value == BeaconPing(200, 65535, 2**64 - 1, (-(2**31), 2**31 - 1), (-(2**15), 2**15 - 1))
    r = Reader(w.varint(2**64))  # 65 bits: one too many for a u64
    with pytest.raises(PostcardError):
        r.u64()
    # Non-minimal varints are accepted, as postcard does.
    assert Reader(bytes([0x80, 0x00])).u16() == 0


def test_a_modem_link_decodes_in_field_order():
    counters = list(range(1, 12))
    payload = w.message(
        w.header(5_000_000_000, 2),
        w.string("micromodem"),
        w.string("tcp:127.0.0.1:4001"),
        w.varint(2),  # Ready
        w.varint(1_000_000_000),
        *[w.varint(c) for c in counters],
    )
    link = decode(ModemLink, payload)
    assert link.state is LinkState.Ready
    assert link.counters == ModemCounters(*counters)
    d = decode_json("navstack/m/modem/beacon/link", payload)
    assert d.type_name == "ModemLink" and (d.t_ns, d.seq) == (5_000_000_000, 2)
    assert d.json["state"] == "Ready"
    assert d.json["counters"]["reports_not_our_turn"] == 11
    assert list(d.json) == sorted(d.json), "serde_json's Value sorts its keys"
    bad = bytearray(payload)
    bad[bad.index(b"tcp:127.0.0.1:4001") + 18] = 3
    with pytest.raises(MalformedBody, match="Serde Deserialization Error"):
        decode(ModemLink, bytes(bad))


KEY_CASES = [
    ("navstack/m/acoustic/tx/beacon", "Transmit"),
    ("navstack/m/acoustic/rx/auv1", "Reception"),
    ("navstack/m/modem/auv1/link", "ModemLink"),
    ("navstack/m/vehicle/auv1/dr", "DeadReckoning"),
    ("navstack/m/vehicle/beacon/nav", "NavFix"),
    ("navstack/m/vehicle/beacon/command", "BeaconCommand"),
    ("navstack/m/vehicle/beacon/dr", "DeadReckoning"),
    ("navstack/m/truth/beacon", "Truth"),
    ("navstack/m/auv/auv1/estimate", "Estimate"),
    ("navstack/m/beacon/state", "PlannerState"),
    ("navstack/m/beacon/plan", "PlannedPath"),
    ("navstack/m/sim/@grant/world-sim", "Grant"),
    ("navstack/m/sim/@ready/localizer-auv1", "Ready"),
    ("navstack/m/sim/stop", "Stop"),
    ("navstack/m/status/beacon-planner", "NodeStatus"),
    ("navstack/m/node/world-sim", None),
    ("navstack/m/auv/*/estimate", None),
    ("navstack/m/auv/auv1/estimate/", None),
    ("navstack/m/nothing/here", None),
    ("navstack/m", None),
    ("elsewhere/m/auv/auv1/estimate", None),
    ("navstack/m/sim/grant/world-sim", None),
    ("navstack/m/truth/$x", None),
]


@pytest.mark.parametrize("key,type_name", KEY_CASES)
def test_keys_map_to_their_message_types(key, type_name):
    assert keys.type_of_key(key) == type_name


def test_parse_names_whose_key_it_is():
    assert keys.parse("m", "navstack/m/acoustic/rx/auv1") == keys.Key("AcousticRx", "auv1")
    assert keys.parse("m", "navstack/m/vehicle/beacon/nav") == keys.Key("BeaconNav")
    assert keys.parse("m", "navstack/m/node/x") == keys.Key("Node", "x")
    assert keys.parse("other", "navstack/m/beacon/state") is None
    assert keys.mission_of("navstack/default/beacon/state") == "default"


def test_decode_json_refuses_a_key_that_is_not_navstacks_and_the_wrong_type():
    e = bytes.fromhex(GOLDEN_ESTIMATE)
    with pytest.raises(DecodeError):
        decode_json("navstack/m/vehicle/beacon/nav", e)
    from navstack_client import UnknownKey

    with pytest.raises(UnknownKey, match="`navstack/m/nothing/here` is not a navstack key"):
        decode_json("navstack/m/nothing/here", e)


def test_the_readmes_echo_lines_are_reproduced_byte_for_byte():
    # README, "navstack echo": the Estimate line, re-encoded from its values.
    estimate_line = '{"key":"navstack/default/auv/auv1/estimate","type":"Estimate","t_ns":94025896,"seq":0,"origin":{"sender":"localizer-auv1","incarnation":5777456787143105730,"seq":0},"msg":{"covariance_m2":[0.7558711188124535,-0.2535314707875467,0.7558711188124535],"header":{"seq":0,"t_ns":94025896},"position_m":[0.13587131941575487,0.13587131941575487],"ranges_accepted":1,"ranges_rejected":0},"error":null,"payload_hex":null,"missed_before":0,"duplicate":false}'
    payload = w.message(
        w.header(94025896, 0),
        w.f64(0.13587131941575487),
        w.f64(0.13587131941575487),
        w.f64(0.7558711188124535),
        w.f64(-0.2535314707875467),
        w.f64(0.7558711188124535),
        w.varint(1),
        w.varint(0),
    )
    att = w.origin("localizer-auv1", 5777456787143105730, 0)
    assert dumps(line_of("navstack/default/auv/auv1/estimate", payload, att, Tally())) == estimate_line
    # The Reception line: its frame as echo showed it in hex.
    rx = json.loads(README_RECEPTION_LINE)
    payload = w.message(
        w.header(20100064516, 2), w.u8(0), w.varint(20100064516), w.blob(bytes.fromhex(rx["msg"]["frame_hex"]))
    )
    att = w.origin("acoustic-channel-emulator", 6503466944321294223, 2)
    assert dumps(line_of("navstack/default/acoustic/rx/auv1", payload, att, Tally())) == README_RECEPTION_LINE


def test_a_payload_that_does_not_decode_keeps_its_bytes_and_why():
    t = Tally()
    line = line_of("navstack/m/auv/a1/estimate", bytes([w.VERSION, 0xFF]), None, t)
    assert line == {
        "key": "navstack/m/auv/a1/estimate",
        "type": "Estimate",
        "t_ns": None,
        "seq": None,
        "origin": None,
        "msg": None,
        "error": "Estimate: malformed body: Hit the end of buffer, expected more data",
        "payload_hex": f"{w.VERSION:02x}ff",
        "missed_before": 0,
        "duplicate": False,
    }
    assert (t.received, t.streams()) == (1, 0)
    line = line_of("navstack/m/nothing/here", bytes([w.VERSION]), w.origin("x", 1, 0), t)
    assert line["type"] is None and line["error"] == "`navstack/m/nothing/here` is not a navstack key"
    assert line["origin"] == {"sender": "x", "incarnation": 1, "seq": 0}


def test_a_transmit_decodes_with_its_frame_inside():
    frame = bytes.fromhex(GOLDEN_PING)
    payload = w.message(w.header(60, 3), w.u8(0), w.blob(frame))
    d = decode_json("navstack/default/acoustic/tx/beacon", payload)
    assert d.type_name == "Transmit" and (d.t_ns, d.seq) == (60, 3)
    assert d.json["frame"]["Ping"]["position_cm"] == [12345, -6789]
    assert d.json["frame_hex"] == GOLDEN_PING
    assert d.json["frame_error"] is None
    bad = w.message(w.header(1, 0), w.u8(2), w.blob(bytes([9, 1, 2])))
    d = decode_json("navstack/m/acoustic/tx/auv1", bad)
    assert d.json["frame_hex"] == "090102" and d.json["frame"] is None
    assert "wire version 9" in d.json["frame_error"]


def origin(seq, incarnation=7):
    return Origin("world-sim", incarnation, seq)


def test_the_tally_counts_gaps_late_fills_and_duplicates_per_stream():
    # wire::json's own test, step for step.
    t = Tally()
    assert t.count("k", origin(10)) == (0, False)
    assert t.count("k", origin(11)) == (0, False)
    assert t.count("k", origin(14)) == (2, False)
    assert t.missed() == 2
    assert t.count("k", origin(12)) == (0, False)
    assert t.count("k", origin(11)) == (0, True)
    assert t.missed() == 1
    assert t.count("other", origin(100)) == (0, False)
    assert t.count("k", origin(0, incarnation=8)) == (0, False)
    assert (t.received, t.duplicates, t.streams()) == (7, 1, 3)
    assert t.gaps() == [("k", "world-sim", 1)]


def test_the_window_takes_new_and_reordered_numbers_and_refuses_duplicates_and_old_ones():
    # wire::origin's own test, step for step.
    w_ = SeqWindow()
    assert w_.accept(0)
    assert not w_.accept(0)
    assert w_.accept(2)
    assert w_.accept(1)
    assert not w_.accept(1)
    assert w_.accept(100)
    assert not w_.accept(100 - SEQ_WINDOW)
    assert w_.accept(100 - SEQ_WINDOW + 1)
    assert w_.accept(1000)
    assert not w_.accept(999 - SEQ_WINDOW + 1 - 1)
    assert not w_.accept(2**64 - 1)
    assert not w_.accept(1001 + MAX_JUMP)
    assert w_.accept(1000 + MAX_JUMP)
    assert not w_.accept(1000)
    fresh = SeqWindow()
    assert fresh.accept(5_000_000)
    assert not fresh.accept(2**64 - 1)


@pytest.mark.parametrize(
    "x,text",
    [
        (10.0, "10.0"),
        (0.5, "0.5"),
        (-0.7, "-0.7"),
        (1e15, "1000000000000000.0"),
        (1e16, "1e16"),
        (1.5e17, "1.5e17"),
        (0.0001, "0.0001"),
        (0.00001, "0.00001"),
        (1e-6, "1e-6"),
        (-2.5e-7, "-2.5e-7"),
        (123456.789, "123456.789"),
        (0.0, "0.0"),
        (-0.0, "-0.0"),
        (5e-324, "5e-324"),
        (1.7976931348623157e308, "1.7976931348623157e308"),
        (float("nan"), "null"),
        (float("inf"), "null"),
    ],
)
def test_floats_are_written_as_serde_json_writes_them(x, text):
    assert format_f64(x) == text
    if text != "null":
        assert float(text) == x


def test_strings_are_escaped_as_serde_json_escapes_them():
    assert dumps({"a": 'q"\\\n\t\x01é'}) == '{"a":"q\\"\\\\\\n\\t\\u0001é"}'


def test_any_mangled_golden_payload_decodes_or_raises_a_decode_error():
    # Every byte of every golden vector set to a few values, and random bytes: never another exception.
    import random

    from test_golden import CASES

    rng = random.Random(8)
    for cls, golden, _ in CASES:
        data = bytes.fromhex(golden)
        variants = [data[:n] for n in range(len(data))]
        for i in range(1, len(data)):
            for v in (0x00, 0x01, 0x02, 0x7F, 0x80, 0xFF):
                variants.append(data[:i] + bytes([v]) + data[i + 1 :])
        variants += [bytes([w.VERSION]) + rng.randbytes(rng.randrange(40)) for _ in range(200)]
        for v in variants:
            try:
                decode(cls, v)
            except DecodeError:
                pass
