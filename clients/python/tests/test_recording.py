"""Every sample of real navstack recordings, decoded here and compared with the JSON the Rust recorder
wrote for it (the message as `navstack echo`'s `msg`), and echo's whole line built for each.

The recordings: the small ones in tests/data (made by `navstack run` with the missions beside them, see
tests/data/README.md), and any named in NAVSTACK_RUN_MCAP (paths separated by `:`; ci.sh passes the
run.mcap of the live run it starts)."""

import json
import os
from collections import Counter
from pathlib import Path

import pytest

from navstack_client import Tally, decode_json, dumps, line_of
from navstack_client.jsonl import decode_origin
from navstack_client.recording import raw_samples, samples_with_json

DATA = Path(__file__).parent / "data"
RECORDINGS = sorted(DATA.glob("*.mcap")) + [
    Path(p) for p in os.environ.get("NAVSTACK_RUN_MCAP", "").split(":") if p
]

# Every message type on the bus but the clock's grants and readies (not recorded) must be covered by
# the committed recordings together.
RECORDED_TYPES = {
    "Transmit",
    "Reception",
    "DeadReckoning",
    "NavFix",
    "BeaconCommand",
    "Truth",
    "Estimate",
    "PlannerState",
    "PlannedPath",
    "Stop",
    "NodeStatus",
    "ModemLink",
}
FRAME_VARIANTS = {"Ping", "Report", "RangeRequest", "Range"}


def frames_of(value) -> set:
    frame = value.get("frame") if isinstance(value, dict) else None
    return set(frame) if isinstance(frame, dict) else set()


@pytest.mark.parametrize("path", RECORDINGS, ids=[p.name for p in RECORDINGS])
def test_every_recorded_sample_decodes_to_the_rust_json(path):
    assert path.exists(), path
    n = 0
    types = Counter()
    tally = Tally()
    for s in samples_with_json(path):
        n += 1
        assert s.json is not None, f"the Rust recorder could not decode a sample on {s.key}"
        d = decode_json(s.key, s.payload)
        types[d.type_name] += 1
        # Equal as parsed JSON (and so with the same floats: both sides print the shortest round trip).
        assert json.loads(dumps(d.json)) == s.json, s.key
        assert d.json == s.json, s.key
        if d.t_ns is not None:
            assert d.t_ns == s.log_time, s.key
        origin = decode_origin(s.attachment)
        assert origin is not None, f"no origin on {s.key}"
        line = line_of(s.key, s.payload, s.attachment, tally)
        assert line["error"] is None and line["msg"] == s.json
        assert line["type"] == d.type_name
        assert line["origin"] == {"sender": origin.sender, "incarnation": origin.incarnation, "seq": origin.seq}
    assert n > 0
    # The recording loses nothing: every stream's origin numbers run 0..n, so the tally misses none.
    assert tally.missed() == 0, tally.gaps()
    print(f"{path.name}: {n} samples, {dict(sorted(types.items()))}")


def test_the_committed_recordings_cover_every_recorded_type_and_frame():
    committed = sorted(DATA.glob("*.mcap"))
    if not committed:
        pytest.skip("no recordings in tests/data")
    types, frames = set(), set()
    for path in committed:
        for s in samples_with_json(path):
            types.add(decode_json(s.key, s.payload).type_name)
            frames |= frames_of(s.json)
    assert RECORDED_TYPES <= types, RECORDED_TYPES - types
    assert FRAME_VARIANTS <= frames, FRAME_VARIANTS - frames


@pytest.mark.parametrize("path", RECORDINGS, ids=[p.name for p in RECORDINGS])
def test_raw_samples_give_the_same_bytes(path):
    raw = list(raw_samples(path))
    paired = list(samples_with_json(path))
    assert [(r.key, r.payload, r.attachment) for r in raw] == [
        (p.key, p.payload, p.attachment) for p in paired
    ]
