"""Compares what `navstack echo` (Rust) and `python -m navstack_client echo` printed for the same run, and
both against the run's recording (run.mcap, everything the run's router saw).

Lines are matched by (key, origin.sender, origin.incarnation, origin.seq). The two echoes are observers
on a best-effort bus, so each may miss a few samples; `missed_before` and `duplicate` depend on what each
one missed, so they are compared only where both saw the same stream history, and checked otherwise by
replaying the Rust echo's own sequence of origins through the Python tally. Everything else of a shared
line must be equal as parsed JSON.

Usage: compare_echoes.py --rust RUST.jsonl --python PY.jsonl [--mcap run.mcap] [--min-shared 0.9]
Exits non-zero, saying why, on any difference.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter

from navstack_client import Origin, Tally
from navstack_client.jsonl import decode_json, decode_origin

PER_OBSERVER = ("missed_before", "duplicate")
# Each parsed line's text, as printed.
TEXT: dict[int, str] = {}


def load(path: str) -> list[dict]:
    lines = []
    with open(path, encoding="utf-8") as f:
        for n, text in enumerate(f, 1):
            if not text.strip():
                continue
            try:
                line = json.loads(text)
            except json.JSONDecodeError as e:
                raise SystemExit(f"{path}:{n}: not JSON ({e}): {text[:200]}")
            TEXT[id(line)] = text.rstrip("\n")
            lines.append(line)
    return lines


def ident(line: dict):
    o = line.get("origin")
    if not o:
        return None
    return (line["key"], o["sender"], o["incarnation"], o["seq"])


def index(lines: list[dict], name: str) -> tuple[dict, Counter]:
    by_id: dict = {}
    stats = Counter()
    for line in lines:
        i = ident(line)
        if i is None:
            stats["without origin"] += 1
            continue
        if i in by_id:
            stats["repeated"] += 1  # a clock re-send: the first copy is the one compared
            continue
        by_id[i] = line
    return by_id, stats


def strip(line: dict) -> dict:
    return {k: v for k, v in line.items() if k not in PER_OBSERVER}


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--rust", required=True)
    p.add_argument("--python", required=True)
    p.add_argument("--mcap")
    p.add_argument("--min-shared", type=float, default=0.9)
    args = p.parse_args()
    failures: list[str] = []

    rust, py = load(args.rust), load(args.python)
    rust_by, rust_stats = index(rust, "rust")
    py_by, py_stats = index(py, "python")
    shared = rust_by.keys() & py_by.keys()
    print(f"lines: rust echo {len(rust)} ({len(rust_by)} distinct), python echo {len(py)} ({len(py_by)} distinct)")
    print(f"shared by (key, sender, incarnation, seq): {len(shared)}; only rust {len(rust_by.keys() - py_by.keys())}, only python {len(py_by.keys() - rust_by.keys())}")
    for name, stats in (("rust", rust_stats), ("python", py_stats)):
        if stats:
            print(f"  {name}: {dict(stats)}")
    if not rust or not py:
        failures.append("an echo printed nothing")
    denominator = max(len(rust_by), len(py_by), 1)
    ratio = len(shared) / denominator
    print(f"shared / the larger echo's distinct lines: {ratio:.1%} (at least {args.min_shared:.0%} required)")
    if ratio < args.min_shared:
        failures.append(f"the echoes share {ratio:.1%} of their lines, less than {args.min_shared:.0%}")

    equal = fully_equal = same_text = 0
    types = Counter()
    for i in sorted(shared, key=str):
        a, b = rust_by[i], py_by[i]
        types[a.get("type")] += 1
        if strip(a) == strip(b):
            equal += 1
            fully_equal += a == b
            same_text += TEXT[id(a)] == TEXT[id(b)]
        elif len(failures) < 20:
            diff = {k: (a.get(k), b.get(k)) for k in a.keys() | b.keys() if a.get(k) != b.get(k)}
            failures.append(f"line {i} differs: {json.dumps(diff)[:600]}")
    print(f"shared lines equal as parsed JSON (all fields but missed_before, duplicate): {equal} of {len(shared)}")
    print(f"  of which equal in every field, missed_before and duplicate too: {fully_equal}")
    print(f"  of which the same text byte for byte (floats printed alike too): {same_text}")
    print(f"  shared lines by type: {dict(sorted(types.items(), key=lambda kv: str(kv[0])))}")
    if equal != len(shared):
        failures.append(f"{len(shared) - equal} shared line(s) differ")

    # The tally: the Python Tally, fed the Rust echo's samples in the Rust echo's order, must give the
    # Rust echo's missed_before and duplicate on every line.
    tally = Tally()
    mismatched = 0
    for line in rust:
        o = line.get("origin")
        if o:
            got = tally.count(line["key"], Origin(o["sender"], o["incarnation"], o["seq"]))
        else:
            tally.not_counted()
            got = (0, False)
        if got != (line["missed_before"], line["duplicate"]):
            mismatched += 1
            if mismatched <= 5:
                failures.append(f"tally of the Rust echo's line {ident(line)}: python {got}, rust {(line['missed_before'], line['duplicate'])}")
    print(f"python Tally replaying the rust echo's {len(rust)} lines: {len(rust) - mismatched} agree on missed_before/duplicate; missed {tally.missed()}, duplicates {tally.duplicates}")
    if mismatched:
        failures.append(f"the Python tally disagrees with the Rust echo on {mismatched} line(s)")
    for name, lines in (("rust", rust), ("python", py)):
        missed = sum(l["missed_before"] for l in lines)
        dups = sum(1 for l in lines if l["duplicate"])
        errors = sum(1 for l in lines if l["error"] is not None)
        print(f"  {name} echo: missed_before summed {missed}, duplicates {dups}, lines with an error {errors}")

    if args.mcap:
        from navstack_client.recording import samples_with_json

        recorded: dict = {}
        n = 0
        for s in samples_with_json(args.mcap):
            n += 1
            o = decode_origin(s.attachment)
            if o is None:
                continue
            recorded.setdefault((s.key, o.sender, o.incarnation, o.seq), s)
        print(f"run.mcap: {n} samples ({len(recorded)} distinct by origin)")
        for name, by in (("rust", rust_by), ("python", py_by)):
            found = same = 0
            for i, line in by.items():
                s = recorded.get(i)
                if s is None:
                    continue
                found += 1
                ok = line["msg"] == s.json and line["type"] == decode_json(s.key, s.payload).type_name
                same += ok
                if not ok and len(failures) < 30:
                    failures.append(f"{name} echo's line {i} is not the recording's: {json.dumps(line['msg'])[:300]} vs {json.dumps(s.json)[:300]}")
            share = found / max(len(by), 1)
            print(f"  {name} echo lines found in run.mcap: {found} of {len(by)} ({share:.1%}), msg equal to the recording's JSON: {same}")
            if same != found:
                failures.append(f"{found - same} {name} echo line(s) differ from the recording")
            if share < 0.99:
                failures.append(f"only {share:.1%} of the {name} echo's lines are in the recording")

    if failures:
        print("FAILED:", file=sys.stderr)
        for f in failures:
            print("  " + f, file=sys.stderr)
        return 1
    print("ok: the Python echo prints what navstack echo prints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
