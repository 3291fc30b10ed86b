#!/usr/bin/env python3
"""Prints the median of every criterion benchmark and its ratio to its group's `exhaustive` baseline.

Run after `cargo bench -p navcore --bench planner`; reads <dir>/<group>/<bench>/new/estimates.json, <dir>
the first argument (default $CARGO_TARGET_DIR/criterion, else target/criterion).
"""
import json
import os
import pathlib
import sys

default = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", "target")) / "criterion"
root = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else default
groups = {}
for est in sorted(root.glob("*/*/new/estimates.json")):
    group, bench = est.parts[-4], est.parts[-3]
    groups.setdefault(group, {})[bench] = json.loads(est.read_text())["median"]["point_estimate"]


def fmt(ns):
    for unit, scale in (("s", 1e9), ("ms", 1e6), ("µs", 1e3)):
        if ns >= scale:
            return f"{ns / scale:.3g} {unit}"
    return f"{ns:.3g} ns"


print("| benchmark | median | vs exhaustive |")
print("|---|---|---|")
for group, benches in groups.items():
    base = benches.get("exhaustive")
    for bench, ns in benches.items():
        ratio = f"{base / ns:.1f}× faster" if base and bench != "exhaustive" else "baseline" if base else "—"
        print(f"| {group}/{bench} | {fmt(ns)} | {ratio} |")
