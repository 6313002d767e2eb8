"""The issue-16 summary: seven ratios, each measured side by side with its peer in one run.

    python -m benchmarks.summary          # print the table (run last by `make bench`)

Every bench that measures one of the figures calls :func:`benchmarks.common.record`,
which writes one JSON file per figure into ``benchmarks/.results/`` (git-ignored); this
script prints them as one table with the target and pass/miss. A figure no bench has
recorded yet shows as 'not measured'.
"""

from __future__ import annotations

import sys

from benchmarks.common import Comparison, RatioRow, ratio_table, recorded

FIGURES: dict[int, tuple[str, Comparison, float]] = {
    1: ("typed Frame/1 640x480 round trip / raw zenoh round trip of the same bytes", "<=", 1.3),
    2: (
        "ObjectLibrary/2 bytes & decode+assemble per frame, 1 of 10 TSDFs changed / /1's",
        "<=",
        0.2,
    ),
    3: ("MpcCbf.step (T=20) / fastest solver on the same QPs", "<=", 1.2),
    4: ("CBF grid, 10 objects, 10x10 m at 5 cm / one plain whole-grid EDT", "<=", 2.0),
    5: ("lockstep loop period / simulator stage alone", "<=", 1.5),
    6: ("default stack start-up / slowest single service's start", "<=", 1.5),
    7: ("realtime 10 Hz with the dashboard: steps on time / steps", ">=", 0.99),
}
"""figure -> (what, comparison, target); 2, 3 and 4 also have a second row (2b: a real
run; 3b: the fastest solver whose result depends only on the QP; 4b: one object
changed)."""

EXTRA: dict[str, tuple[str, Comparison, float]] = {
    "2b": ("ObjectLibrary/2 bytes per frame of a lockstep narrow_gap run / as /1", "<=", 0.2),
    "3b": ("MpcCbf.step (T=20) / fastest bit-repeatable solver on the same QPs", "<=", 1.2),
    "4b": ("CBF grid, a frame where one object changed / one plain EDT", "<=", 0.5),
    "7b": ("realtime 10 Hz: frame-to-command p99 / one period", "<", 1.0),
}


def rows() -> list[RatioRow]:
    """The figures in table order, as last recorded."""
    keys = []
    for k, v in FIGURES.items():
        keys.append((str(k), *v))
        if f"{k}b" in EXTRA:  # the second row right after its figure
            keys.append((f"{k}b", *EXTRA[f"{k}b"]))
    return [recorded(key, what, cmp, target) for key, what, cmp, target in keys]


def main() -> int:
    ratio_table(rows())
    return 0


if __name__ == "__main__":
    sys.exit(main())
