"""What every benchmark shares: ports, timing, statistics, tables and the issue-16 figures.

Benchmarks run from the repository root as modules (``python -m benchmarks.bench_cbf``),
so ``schemas``, ``services``, ``tests`` and ``benchmarks`` import without path tricks.

* :func:`free_port` (the stack runner's): a free TCP port on 127.0.0.1 (every server of a
  bench binds there).
* :func:`timed`, :func:`interleaved`: wall times of calls, with untimed-for-the-statistics
  warm-up calls kept apart (:class:`Timing`'s ``cold`` and ``warm``), and several cases
  timed in turn so that load from other work falls on all of them alike.
* :func:`percentile`, :func:`summarize`: median, p90, p99 and max of a sample.
* :class:`Table`, :class:`Column`: fixed-width or markdown tables, printed row by row.
* :class:`RatioRow`, :func:`record`, :func:`ratio_table`: a ratio against its target
  (pass/miss); benches store the issue-16 figures with :func:`record`,
  ``benchmarks.summary`` prints them.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from services.foundation.stack_process import free_port as free_port

ROOT = Path(__file__).resolve().parents[1]
"""the repository root (benchmarks that start processes run them there)"""
RESULTS = Path(
    os.environ.get("SEMNAV_BENCH_RESULTS") or Path(__file__).resolve().parent / ".results"
)
"""where :func:`record` keeps one JSON file per issue-16 figure (git-ignored;
``SEMNAV_BENCH_RESULTS`` moves it, so a smoke run does not overwrite the figures)"""


def wait_until(
    predicate: Callable[[], object], timeout: float, what: str, interval: float = 0.1
) -> None:
    """Poll ``predicate`` until it is truthy; RuntimeError naming ``what`` after
    ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(interval)


# -- timing ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Timing:
    """Wall times (s) of the calls of :func:`timed`: the first ``warmup`` calls (``cold``:
    first-call set-up, caches, JIT) apart from the rest (``warm``, the steady state the
    statistics are taken over)."""

    cold: list[float]
    warm: list[float]

    def ms(self) -> list[float]:
        """The warm times in ms."""
        return [1e3 * t for t in self.warm]


def timed(fn: Callable[[], object], repeats: int, warmup: int = 0) -> Timing:
    """Time ``warmup + repeats`` calls of ``fn()``; the first ``warmup`` are ``cold``."""
    times = []
    for _ in range(warmup + repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return Timing(cold=times[:warmup], warm=times[warmup:])


def interleaved(
    cases: dict[str, Callable[[], object]], repeats: int, warmup: int = 1
) -> dict[str, list[float]]:
    """Wall times (s) of each case, the cases timed in turn within every repeat (so that a
    machine shared with other work slows all of them alike); each case is first called
    ``warmup`` times untimed."""
    for fn in cases.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return times


# -- statistics --------------------------------------------------------------------------
PercentileMethod = Literal["linear", "nearest", "weibull"]
Sample = Sequence[float] | npt.NDArray[np.float64]


def percentile(xs: Sample, q: float, method: PercentileMethod = "linear") -> float:
    """The ``q``-th percentile (0-100) of ``xs``. ``linear`` interpolates between order
    statistics (numpy's default); ``nearest`` takes the order statistic nearest to
    ``q / 100 * (n - 1)``; ``weibull`` is ``statistics.quantiles``' exclusive method (for
    n >= 9; below, it stays within the sample)."""
    if not len(xs):
        raise ValueError("percentile of an empty sample")
    return float(np.percentile(np.asarray(xs, dtype=float), q, method=method))


median = statistics.median


@dataclass(frozen=True)
class Stats:
    """Summary of one sample, in the sample's unit (times scaled by :func:`summarize`)."""

    n: int
    median: float
    p90: float
    p99: float
    max: float


def summarize(xs: Sample, scale: float = 1.0, method: PercentileMethod = "linear") -> Stats:
    """Median, p90, p99 and max of ``xs`` times ``scale`` (1e3: seconds to ms)."""
    a = np.asarray(xs, dtype=float) * scale
    return Stats(
        n=len(a),
        median=float(np.median(a)),
        p90=percentile(a, 90, method),
        p99=percentile(a, 99, method),
        max=float(a.max()),
    )


# -- tables ------------------------------------------------------------------------------
Format = str | Callable[[object], str]


@dataclass(frozen=True)
class Column:
    """One column: its header, width (fixed-width tables), alignment (``<`` or ``>``, for
    header and cells alike), the cell format (a format spec such as ``".2f"`` or a
    function of the value), what a cell of ``None`` shows, and the separator before it."""

    name: str
    width: int = 0
    fmt: Format = ""
    align: Literal["<", ">"] = ">"
    missing: str = ""
    sep: str = " "

    def cell(self, value: object) -> str:
        if value is None:
            return self.missing
        if callable(self.fmt):
            return self.fmt(value)
        return format(value, self.fmt)


@dataclass
class Table:
    """A table printed as it fills: the header on construction (after ``title``, if
    any), then one line per :meth:`row`. ``markdown`` style gives ``| a | b |`` rows under
    a ``|---|`` line and ignores widths; ``plain`` pads each cell to its column's width.
    ``rule`` (plain only) draws a line of ``-`` under the header."""

    columns: list[Column]
    title: str | None = None
    style: Literal["plain", "markdown"] = "plain"
    rule: bool = False
    header: bool = True
    lines: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.title is not None:
            self._emit(self.title)
        if not self.header:
            return
        if self.style == "markdown":
            self._emit(self._markdown([c.name for c in self.columns]))
            self._emit("|" + "---|" * len(self.columns))
            return
        head = self._join([c.name for c in self.columns])
        self._emit(head)
        if self.rule:
            self._emit("-" * len(head))

    def _emit(self, line: str) -> None:
        self.lines.append(line)
        print(line)

    @staticmethod
    def _markdown(cells: Sequence[str]) -> str:
        return "|" + "|".join(f" {c} " if c else " " for c in cells) + "|"

    def _join(self, cells: Sequence[str]) -> str:
        out = ""
        for i, (c, text) in enumerate(zip(self.columns, cells, strict=True)):
            out += ("" if i == 0 else c.sep) + f"{text:{c.align}{c.width}s}"
        return out

    def row(self, *values: object) -> str:
        """Print one row (one value per column) and return its line."""
        if len(values) != len(self.columns):
            raise ValueError(f"{len(values)} values for {len(self.columns)} columns")
        cells = [c.cell(v) for c, v in zip(self.columns, values, strict=True)]
        markdown = self.style == "markdown"
        line = self._markdown(cells) if markdown else self._join(cells)
        self._emit(line)
        return line

    def span(self, first: object, text: str) -> str:
        """A plain row of the first cell and ``text`` right-aligned over the rest."""
        c0 = self.columns[0]
        rest = sum(len(c.sep) + c.width for c in self.columns[1:]) - len(self.columns[1].sep)
        line = f"{c0.cell(first):{c0.align}{c0.width}s}{self.columns[1].sep}{text:>{rest}s}"
        self._emit(line)
        return line


# -- ratios against targets (issue 16) ---------------------------------------------------
Comparison = Literal["<=", ">=", "<", ">"]


@dataclass(frozen=True)
class RatioRow:
    """A measured ratio (or None: not measured) against its target, e.g. ``<= 1.3``."""

    key: str
    measure: str
    value: float | None
    cmp: Comparison
    target: float
    detail: str = ""

    @property
    def passed(self) -> bool | None:
        """Whether the value meets the target; None when nothing was measured."""
        if self.value is None:
            return None
        v, t = self.value, self.target
        return {"<=": v <= t, ">=": v >= t, "<": v < t, ">": v > t}[self.cmp]

    @property
    def verdict(self) -> str:
        return {True: "pass", False: "miss", None: "not measured"}[self.passed]

    @property
    def target_text(self) -> str:
        return self.cmp + format(self.target, "g")


def record(key: str, ratio: float, detail: str = "") -> None:
    """Store one issue-16 figure (``key`` is the figure number, or e.g. ``"4b"`` for a
    second row) for ``benchmarks.summary``."""
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{key}.json").write_text(
        json.dumps({"ratio": ratio, "detail": detail, "when": time.strftime("%Y-%m-%d %H:%M:%S")})
    )


def recorded(key: str, measure: str, cmp: Comparison, target: float) -> RatioRow:
    """The row of figure ``key`` as last recorded (value None when it never was)."""
    path = RESULTS / f"{key}.json"
    if not path.exists():
        return RatioRow(key, measure, None, cmp, target)
    got = json.loads(path.read_text())
    return RatioRow(key, measure, float(got["ratio"]), cmp, target, got.get("detail") or "")


def ratio_table(rows: Sequence[RatioRow], measure_width: int = 78) -> Table:
    """Print ``rows`` as ``#, measure, ratio, target, result (detail)``."""
    table = Table(
        [
            Column("#", 3, align="<"),
            Column("measure", measure_width, align="<"),
            Column("ratio", 7, ".2f", missing="-"),
            Column("target", 8),
            Column("result", 0, align="<", sep="  "),
        ]
    )
    for r in rows:
        result = r.verdict + (f"  ({r.detail})" if r.detail and r.value is not None else "")
        table.row(r.key, r.measure, r.value, r.target_text, result)
    return table
