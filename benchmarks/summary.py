"""The issue-16 summary: seven ratios, each measured side by side with its peer in one run.

    python benchmarks/summary.py          # print the table (run last by `make bench`)

Every bench that measures one of the figures calls :func:`record`, which writes one JSON
file per figure into ``benchmarks/.results/`` (git-ignored); this script prints them as
one table with the target and pass/miss. A figure no bench has recorded yet shows as
'not measured'.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / ".results"

FIGURES: dict[int, tuple[str, str, float]] = {
    1: ("typed Frame/1 640x480 round trip / raw zenoh round trip of the same bytes", "<=", 1.3),
    2: ("ObjectLibrary bytes per frame, most TSDFs unchanged / today's", "<=", 0.2),
    3: ("MpcCbf.step (T=20) / fastest solver on the same QPs", "<=", 1.2),
    4: ("CBF grid, 10 objects, 10x10 m at 5 cm / one plain whole-grid EDT", "<=", 2.0),
    5: ("lockstep loop period / simulator stage alone", "<=", 1.5),
    6: ("default stack start-up / slowest single service's start", "<=", 1.5),
    7: ("realtime 10 Hz with the dashboard: steps on time / steps", ">=", 0.99),
}
"""figure -> (what, comparison, target); 4 also has a second row, one object changed."""


def record(key: str, ratio: float, detail: str = "") -> None:
    """Store one figure (``key`` is the figure number, or e.g. ``"4b"`` for a second row)."""
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{key}.json").write_text(
        json.dumps({"ratio": ratio, "detail": detail, "when": time.strftime("%Y-%m-%d %H:%M:%S")})
    )


EXTRA: dict[str, tuple[str, str, float]] = {
    "4b": ("CBF grid, a frame where one object changed / one plain EDT", "<=", 0.5),
    "7b": ("realtime 10 Hz: frame-to-command p99 / one period", "<", 1.0),
}


def main() -> int:
    rows = [(str(k), *v) for k, v in FIGURES.items()]
    rows.insert(4, ("4b", *EXTRA["4b"]))
    rows.append(("7b", *EXTRA["7b"]))
    print(f"{'#':3s} {'measure':78s} {'ratio':>7s} {'target':>8s}  result")
    for key, what, cmp, target in rows:
        path = RESULTS / f"{key}.json"
        if not path.exists():
            print(f"{key:3s} {what:78s} {'-':>7s} {cmp + format(target, 'g'):>8s}  not measured")
            continue
        got = json.loads(path.read_text())
        r = float(got["ratio"])
        ok = {"<=": r <= target, ">=": r >= target, "<": r < target}[cmp]
        note = f"  ({got['detail']})" if got.get("detail") else ""
        print(
            f"{key:3s} {what:78s} {r:7.2f} {cmp + format(target, 'g'):>8s}  "
            f"{'pass' if ok else 'miss'}{note}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
