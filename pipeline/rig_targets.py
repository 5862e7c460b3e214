#!/usr/bin/env python3
"""Reads the table pipeline/bench-rig prints (stdin) and prints, per row, which of issue 6's
targets hold: joints mean <= 8 mm, worst <= 20 mm, posed mean <= 8 mm, posed p95 <= 20 mm,
time <= 30 s."""

import sys

TARGETS = [
    ("joints mean", 2, 8.0),
    ("worst", 3, 20.0),
    ("posed mean", 4, 8.0),
    ("posed p95", 5, 20.0),
    ("time", 7, 30.0),
]

for line in sys.stdin:
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    if len(cells) < 8 or cells[0] in ("input", "---"):
        continue
    try:
        values = [float(cells[i]) for _, i, _ in TARGETS]
    except ValueError:
        continue
    misses = [f"{name} {v:.1f} > {t:g}" for (name, _, t), v in zip(TARGETS, values) if v > t]
    verdict = "misses: " + ", ".join(misses) if misses else "all hold"
    print(f"- {cells[0]} with {cells[1]}: {verdict}")
