"""benchmarks.common: the statistics, tables and ratio rows every benchmark prints."""

from __future__ import annotations

import json
import socket
import statistics
from pathlib import Path

import pytest

from benchmarks import common
from benchmarks.common import Column, RatioRow, Table, percentile, summarize, timed


def test_percentile_methods_match_what_the_benches_used_before() -> None:
    xs = [0.31, 0.02, 0.77, 0.45, 0.12, 0.93, 0.58, 0.66, 0.29, 0.81, 0.04, 0.5]
    s = sorted(xs)
    assert percentile(xs, 90, "nearest") == s[round(0.9 * (len(s) - 1))]
    assert percentile(xs, 90, "weibull") == pytest.approx(statistics.quantiles(xs, n=10)[-1])
    assert percentile([1.0, 2.0, 3.0, 4.0], 50) == 2.5
    with pytest.raises(ValueError, match="empty"):
        percentile([], 50)


def test_summarize_scales_seconds_to_milliseconds() -> None:
    st = summarize([0.001, 0.002, 0.003, 0.004, 0.010], 1e3)
    assert (st.n, st.median, st.max) == (5, 3.0, 10.0)
    assert st.p90 == pytest.approx(7.6) and st.p99 == pytest.approx(9.76)


def test_timed_keeps_the_warm_up_calls_apart() -> None:
    calls: list[int] = []
    t = timed(lambda: calls.append(1), repeats=4, warmup=2)
    assert len(calls) == 6 and len(t.cold) == 2 and len(t.warm) == 4
    assert all(x >= 0.0 for x in t.cold + t.warm)
    assert t.ms() == [1e3 * x for x in t.warm]


def test_plain_table_pads_and_aligns_like_an_f_string(capsys: pytest.CaptureFixture[str]) -> None:
    table = Table(
        [
            Column("case", 10, align="<"),
            Column("median ms", 9, ".3f"),
            Column("ratio", 7, ".2f", sep=" | "),
        ],
        rule=True,
    )
    table.row("a", 1.23456, None)
    table.span("b", "(skipped)")
    out = capsys.readouterr().out.splitlines()
    assert out == [
        f"{'case':<10} {'median ms':>9} | {'ratio':>7}",
        "-" * len(out[0]),
        f"{'a':<10} {1.23456:9.3f} | {'':>7}",
        f"{'b':<10} {'(skipped)':>19}",
    ]
    with pytest.raises(ValueError, match="2 values for 3 columns"):
        table.row("c", 1.0)


def test_markdown_table(capsys: pytest.CaptureFixture[str]) -> None:
    table = Table([Column("mode"), Column("ms", fmt=".1f"), Column("target")], style="markdown")
    table.row("journal", 12.345, "")
    assert capsys.readouterr().out.splitlines() == [
        "| mode | ms | target |",
        "|---|---|---|",
        "| journal | 12.3 | |",
    ]


@pytest.mark.parametrize(
    ("cmp", "value", "verdict"),
    [
        ("<=", 1.3, "pass"),
        ("<=", 1.31, "miss"),
        (">=", 0.99, "pass"),
        (">=", 0.98, "miss"),
        ("<", 1.0, "miss"),
        ("<", 0.99, "pass"),
        (">", 2.0, "miss"),
        ("<=", None, "not measured"),
    ],
)
def test_ratio_row_verdict(cmp: common.Comparison, value: float | None, verdict: str) -> None:
    row = RatioRow("1", "typed / raw", value, cmp, {"<=": 1.3, ">=": 0.99, "<": 1.0, ">": 2.0}[cmp])
    assert row.verdict == verdict


def test_record_and_summary_table(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from benchmarks import summary

    monkeypatch.setattr(common, "RESULTS", tmp_path / ".results")
    common.record("1", 1.25, "4.1 ms typed")
    common.record("7", 0.5)
    assert json.loads((tmp_path / ".results" / "1.json").read_text())["ratio"] == 1.25
    rows = {r.key: r for r in summary.rows()}
    assert [r.key for r in summary.rows()] == [
        "1",
        "2",
        "2b",
        "3",
        "3b",
        "4",
        "4b",
        "5",
        "6",
        "7",
        "7b",
    ]
    assert (rows["1"].verdict, rows["7"].verdict, rows["2"].verdict) == (
        "pass",
        "miss",
        "not measured",
    )
    summary.main()
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["#", "measure", "ratio", "target", "result"]
    assert out[1].endswith("   1.25    <=1.3  pass  (4.1 ms typed)")
    assert out[2].endswith("      -    <=0.2  not measured")


def test_free_port_is_free_on_loopback() -> None:
    port = common.free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
