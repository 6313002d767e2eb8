"""Text of the dashboard's panels as markdown/HTML (pure functions of the state)."""

from __future__ import annotations

import collections
from collections.abc import Iterable, Mapping

import numpy as np

from schemas.messages import Message, ObjectLibrary, Path, Plan, SimEvent, VelocityCommand
from services.dashboard.colors import (
    CUTOFF_CONTOUR_COLOR,
    ZERO_CONTOUR_COLOR,
    consistency_colors,
    consistency_legend,
    hex_color,
)

NO_DATA = "_no data yet_"


def streams_markdown(
    latest: Mapping[str, Message],
    counts: Mapping[str, int],
    suffixes: Iterable[str],
    now_wall: float,
) -> str:
    """The streams table: messages received, newest seq, sim stamp and wall-clock age.

    A stream nobody has published on says "no data yet".
    """
    lines = ["| stream | msgs | seq | stamp | age |", "|---|---:|---:|---:|---:|"]
    for s in suffixes:
        msg = latest.get(s)
        if msg is None:
            lines.append(f"| `{s}` | 0 | | | {NO_DATA} |")
            continue
        age = max(0.0, now_wall - msg.wall_time)
        lines.append(
            f"| `{s}` | {counts.get(s, 0)} | {msg.seq} | {msg.stamp:.1f} s | {age:.1f} s |"
        )
    return "\n".join(lines)


def objects_markdown(library: ObjectLibrary | None) -> str:
    """The per-object table: id, class, stationarity, E[v] (with its colour), observations."""
    if library is None:
        return f"**Mapped objects**: {NO_DATA} (waiting for `mapper/objects`)"
    if not library.objects:
        return f"**Mapped objects** (library seq {library.seq}): none yet"
    objs = sorted(library.objects, key=lambda o: o.id)
    cols = consistency_colors(np.array([o.consistency for o in objs]))
    lines = [
        f"**Mapped objects** ({len(objs)}, library seq {library.seq})",
        "",
        "| id | class | s | E[v] | obs | last seen |",
        "|---:|---|:---:|---:|---:|---:|",
    ]
    for o, c in zip(objs, cols, strict=True):
        sw = hex_color((int(c[0]), int(c[1]), int(c[2])))
        kind = "static" if o.stationarity == 1 else "dynamic"
        lines.append(
            f"| {o.id} | {o.class_name} | {kind} | "
            f'<span style="color:{sw}">■</span> {o.consistency:.2f} | {o.n_observations} '
            f"| {o.last_seen:.1f} s |"
        )
    return "\n".join(lines)


def controller_markdown(
    cmd: VelocityCommand | None,
    plan: Plan | None,
    solve_ms: Iterable[float],
    status_counts: Mapping[str, int] | None = None,
    path: Path | None = None,
    waiting: int = 0,
) -> str:
    """The controller panel: status, command, h at the robot, solve time, global path.

    Solve time as last and mean; the statuses of the commands that answered a frame
    (``waiting``: those sent before the first frame, counted apart); the global planner's
    path as status, length and why it was planned.
    """
    if cmd is None and plan is None:
        return f"**Controller**: {NO_DATA} (waiting for `controller/cmd_vel`)"
    lines = ["**Controller**", ""]
    if cmd is not None:
        times = np.array(list(solve_ms), dtype=np.float64)
        mean = f", mean {times.mean():.1f} ms over {times.size}" if times.size else ""
        h = "–" if cmd.h is None else f"{cmd.h:.3f}"
        lines += [
            f"- status **{cmd.status}** (seq {cmd.seq}, frame {cmd.frame_seq})",
            f"- v = ({cmd.vx:+.2f}, {cmd.vy:+.2f}) m/s, ω = {cmd.omega:+.2f} rad/s",
            f"- h at robot: {h}",
            f"- solve: {cmd.solve_ms:.1f} ms{mean}",
        ]
        if cmd.status == "stale_map":
            lines.append("- stopped: the map is not current (why: CBF panel, service health)")
        if status_counts or waiting:
            counts = ", ".join(f"{k} {v}" for k, v in sorted((status_counts or {}).items()))
            before = f" ({waiting} before the first frame)" if waiting else ""
            lines.append(f"- statuses so far: {counts or 'none'}{before}")
    else:
        lines.append(f"- command: {NO_DATA}")
    if plan is not None:
        hmin = float(plan.h.min()) if plan.h.size else float("nan")
        lines.append(
            f"- plan: {plan.controller}, T = {plan.inputs.shape[0]}, dt = {plan.dt:.2f} s, "
            f"γ̄ = {plan.gamma:.3f}, min h = {hmin:.3f}"
        )
    if path is None:
        lines.append("- global path: none (no planner: local only)")
    elif path.status == "ok":
        lines.append(
            f"- global path **ok**: {path.length:.2f} m, {path.waypoints.shape[0]} waypoints, "
            f"planned at t = {path.planned_stamp:.1f} s ({path.reason or '-'}), "
            f"frame {path.frame_seq}"
        )
    else:
        lines.append(
            f"- global path **{path.status}** (frame {path.frame_seq}): the "
            "controller heads for the goal"
        )
    return "\n".join(lines)


def cbf_markdown(
    params: Mapping[str, float] | None,
    mode: str | None,
    library_seq: int,
    degraded: str | None = None,
    library_stamp: float | None = None,
) -> str:
    """The CBF panel: the parameters the CBF service used for its newest grid.

    When the grid is not built from the newest library (CbfGrid ``degraded``), it says
    that the map shown is not current and why.
    """
    if params is None or mode is None:
        return f"CBF in use: {NO_DATA}"
    p = params
    built = f"library {library_seq}" + (
        "" if library_stamp is None else f", t = {library_stamp:.1f} s"
    )
    text = (
        f"CBF in use: **{mode}**, λc {p['lambda_c']:.2f}, λs {p['lambda_s']:.2f}, "
        f"b {p['bias']:.2f} m, cutoff {p['cutoff']:.2f}, θ0 {p['theta_zero']:.2f} m "
        f"({built})"
    )
    if degraded is not None:
        text += f"\n\n**CBF degraded: the map is not current** ({built} shown): {degraded}"
    return text


def events_markdown(events: Iterable[SimEvent], limit: int = 8) -> str:
    """The newest simulation events, newest first."""
    evs = list(events)[-limit:][::-1]
    if not evs:
        return f"**Events**: {NO_DATA}"
    lines = ["**Events**", ""]
    for e in evs:
        what = e.kind.replace("_", " ")
        obj = f" {e.object_name}" if e.object_name else ""
        why = f" ({e.reason})" if e.reason else ""
        lines.append(f"- t = {e.stamp:.1f} s: {what}{obj}{why}")
    return "\n".join(lines)


def legend_html() -> str:
    """Legend of the scene colours: E[v] scale and the two CBF contours."""
    sw = "".join(
        f'<span style="background:{hex_color(c)};padding:0 9px;margin-right:2px"></span>'
        for _, c in consistency_legend(5)
    )
    zero, cut = hex_color(ZERO_CONTOUR_COLOR), hex_color(CUTOFF_CONTOUR_COLOR)
    return (
        '<div style="font-size:12px;line-height:1.7;padding:0 12px">'
        f"<div>objects by consistency E[v]: 0 {sw} 1</div>"
        f'<div><span style="color:{zero}">━━</span> h = 0 (unsafe inside) &nbsp;'
        f'<span style="color:{cut}">━━</span> h = cutoff (cautious inside)</div>'
        "<div>━ black: true path, blue: estimated path, green: MPC plan, "
        "purple: global path</div>"
        "</div>"
    )


def summarize_counts(values: Iterable[str]) -> dict[str, int]:
    """Count occurrences (helper for status histograms)."""
    return dict(collections.Counter(values))
