"""``semnav evaluate``: scenes, episodes, their table, the summary and the report.

Output in ``out``: ``scenes/``, ``episodes/<episode>/`` (what ``semnav run`` writes, plus
``episode.json``, the finished row), ``episodes.csv`` (rewritten atomically, in plan
order, after every finished episode, so an interrupted evaluation leaves a valid partial
table), ``evaluation.json`` (the settings, checked on ``--resume``), ``summary.json`` and
``report.md`` with ``figures/``.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from services.runner.evaluation.config import EvaluationSettings
from services.runner.evaluation.episodes import (
    COLUMNS,
    Episode,
    format_row,
    plan,
)
from services.runner.evaluation.report import write_report
from services.runner.evaluation.running import done_row
from services.runner.evaluation.summary import summarise
from services.scenes import scene_toml, write_scenes

Row = dict[str, Any]
RESUMABLE_KEYS = (
    "families",
    "scenes_per_family",
    "seed",
    "controllers",
    "noise",
    "gamma",
    "time_limit_factor",
    "time_limit_min",
    "nominal_speed",
    "set",
)
"""Settings an evaluation is resumed with unchanged (workers, scheduler may change)."""


class EvaluationError(RuntimeError):
    """A refused evaluation (e.g. --resume with other settings, an existing DIR)."""


def write_csv(path: Path, rows: list[Row]) -> None:
    """episodes.csv, atomically (a reader never sees half a file)."""
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow(format_row(r))
    tmp.replace(path)


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file with a header, as strings."""
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _scenes(settings: EvaluationSettings) -> dict[str, list[Path]]:
    from services.scenes import generate_scene

    out = settings.out / "scenes"
    files: dict[str, list[Path]] = {}
    for fam in settings.families:
        if settings.resume and out.is_dir():  # the same scenes, or refuse
            for k in range(settings.scenes_per_family):
                scene = generate_scene(fam, settings.seed, k)
                path = out / f"{scene.name}.toml"
                if path.is_file() and path.read_text() != scene_toml(scene):
                    raise EvaluationError(
                        f"{path} differs from the scene the seed gives; not resuming over it"
                    )
        files[fam] = write_scenes(fam, settings.scenes_per_family, settings.seed, out)
    return files


class Progress:
    """One line: done / total, success and failure rates so far, rate and ETA."""

    def __init__(self, total: int, already: int, stream: TextIO = sys.stderr) -> None:
        self.total, self.already = total, already
        self.start = time.monotonic()
        self.stream = stream

    def line(self, rows: list[Row]) -> str:
        """The progress line after ``rows``: episodes done, end-reason rates and time left."""
        done = len(rows)
        new = max(0, done - self.already)
        el = time.monotonic() - self.start
        count: dict[str, int] = {}
        for r in rows:
            count[str(r.get("end_reason"))] = count.get(str(r.get("end_reason")), 0) + 1
        rates = " ".join(f"{k} {100 * v / max(done, 1):.0f}%" for k, v in sorted(count.items()))
        eta = "-"
        if new > 0 and done < self.total:
            s = el / new * (self.total - done)
            eta = f"{int(s // 3600)}:{int(s % 3600 // 60):02d}:{int(s % 60):02d}"
        return f"[{done}/{self.total}] {rates}  {3600 * new / max(el, 1e-9):.0f} ep/h  ETA {eta}"

    def show(self, rows: list[Row]) -> None:
        """Print the progress line (over the previous one)."""
        print("\r" + self.line(rows).ljust(100), end="", file=self.stream, flush=True)


def _check_out(settings: EvaluationSettings) -> None:
    meta = settings.out / "evaluation.json"
    if settings.resume:
        if not meta.is_file():
            raise EvaluationError(f"--resume: {meta} does not exist (nothing to resume)")
        before = json.loads(meta.read_text())
        now = json.loads(settings.model_dump_json())
        # a key an older evaluation.json lacks held its default then
        defaults = json.loads(EvaluationSettings().model_dump_json())
        changed = [k for k in RESUMABLE_KEYS if before.get(k, defaults[k]) != now[k]]
        if changed:
            raise EvaluationError(
                "--resume with other settings than the evaluation in "
                f"{settings.out}: {', '.join(changed)}"
            )
    elif (settings.out / "episodes.csv").exists():
        raise EvaluationError(
            f"{settings.out} already holds an evaluation; use --resume to "
            "continue it or another --out"
        )


def evaluate(
    settings: EvaluationSettings, runner: str = "dask", stream: TextIO = sys.stderr
) -> dict[str, Any]:
    """Run the evaluation; returns the summary.

    ``runner="serial"`` runs the episodes in this process without Dask (tests of the
    bookkeeping).
    """
    from services.runner.evaluation.execute import run_dask, run_serial

    _check_out(settings)
    settings.out.mkdir(parents=True, exist_ok=True)
    (settings.out / "evaluation.json").write_text(settings.model_dump_json(indent=1))
    episodes = plan(settings, _scenes(settings))
    order = {e.episode: i for i, e in enumerate(episodes)}
    rows: dict[str, Row] = {}
    for e in episodes:
        if settings.resume and (r := done_row(e)) is not None:
            rows[e.episode] = r
    todo = [e for e in episodes if e.episode not in rows]
    csv_path = settings.out / "episodes.csv"
    progress = Progress(len(episodes), len(rows), stream)

    def ordered() -> list[Row]:
        return [rows[k] for k in sorted(rows, key=order.__getitem__)]

    def on_row(row: Row) -> None:
        if row.get("episode") not in order or rows.get(row["episode"]) == row:
            return  # not ours, or seen already (from the queue, then the task's result)
        rows[row["episode"]] = row
        write_csv(csv_path, ordered())
        progress.show(ordered())

    write_csv(csv_path, ordered())
    started = time.monotonic()
    try:
        if todo:
            if runner == "serial":
                run_serial(todo, on_row, reuse=not settings.fresh_stacks)
            else:
                run_dask(
                    todo,
                    settings.workers,
                    settings.scheduler,
                    settings.dashboard,
                    settings.batch_size,
                    settings.retries,
                    on_row,
                    reuse=not settings.fresh_stacks,
                )
    except KeyboardInterrupt:
        write_csv(csv_path, ordered())
        print(
            f"\ninterrupted: {len(rows)} of {len(episodes)} episodes in {csv_path}; "
            "continue with --resume",
            file=stream,
        )
        raise
    wall = time.monotonic() - started
    print(file=stream)
    final = ordered()
    write_csv(csv_path, final)
    # the summary reads the rows as written, so it is the same from the CSV alone
    table = read_csv(csv_path)
    summary = summarise(
        table, settings.controllers, settings.noise, settings.families, wall, settings.workers
    )
    summary["throughput"]["scheduler"] = settings.scheduler or "LocalCluster on 127.0.0.1"
    summary["throughput"]["episodes_per_hour"] = 3600.0 * len(todo) / wall if todo else None
    summary["throughput"]["episodes_run"] = len(todo)
    summary["throughput"]["episodes_resumed"] = len(episodes) - len(todo)
    (settings.out / "summary.json").write_text(json.dumps(summary, indent=1))
    write_report(settings.out, table, summary, json.loads(settings.model_dump_json()))
    return summary


def episodes_of(settings: EvaluationSettings) -> list[Episode]:
    """The plan of ``settings`` (writes the scenes)."""
    return plan(settings, _scenes(settings))
