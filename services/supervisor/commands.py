"""``semnav status`` and ``semnav kill|freeze|resume|restart|delay``.

They talk to a running stack's supervisor through its HTTP API
(:mod:`services.supervisor.api`).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from schemas.messages import STATUS_STALE_AFTER
from services.foundation.stack import DEFAULT_API

ACTIONS = ("kill", "freeze", "resume", "restart", "delay")
"""What ``semnav ACTION SERVICE`` asks of the supervisor (POST /services/SERVICE/ACTION)."""


ROW_KEYS = ("name", "state", "alive", "pid", "restarts")
"""What every service row of the API has (``Supervisor.describe``)."""


def error_lines(body: Any) -> list[str]:
    """The lines of an API error answer.

    Its ``detail``, or one ``parameter: message`` per error of a list (FastAPI's 422, e.g.
    ``seconds: Input should be greater than 0``).
    """
    detail = body.get("detail", body) if isinstance(body, dict) else body
    if not isinstance(detail, list) or not all(isinstance(e, dict) for e in detail):
        return [str(detail)]
    lines = []
    for e in detail:
        loc = [str(p) for p in e.get("loc", [])]
        # loc starts with where the parameter was (query, path, body)
        lines.append(f"{'.'.join(loc[1:]) or '.'.join(loc) or 'request'}: {e.get('msg', e)}")
    return lines


def _api(method: str, url: str) -> Any:
    """One request to the API, its JSON answer; SystemExit saying why when it fails."""
    import httpx

    try:
        r = httpx.request(method, url, timeout=10.0)
    except httpx.HTTPError as exc:
        raise SystemExit(
            f"semnav: cannot reach the supervisor at {url} ({exc}); is it up?"
        ) from None
    try:
        body = r.json()
    except ValueError:
        raise SystemExit(
            f"semnav: {url} answered HTTP {r.status_code} without JSON; is that the "
            "supervisor's API?"
        ) from None
    if r.status_code >= 400:
        raise SystemExit("\n".join(f"semnav: {line}" for line in error_lines(body)))
    return body


def _rows(body: Any, url: str) -> list[dict[str, Any]]:
    """``body`` if it is a list of service rows; SystemExit naming ``url`` if not."""
    if not isinstance(body, list) or not all(
        isinstance(r, dict) and all(k in r for k in ROW_KEYS) for r in body
    ):
        raise SystemExit(
            f"semnav: {url} did not answer service rows; is that the supervisor's API?"
        )
    return body


def cmd_status(args: argparse.Namespace) -> int:
    """Print one row per service (state, alive, pid, restarts, rate, rejected, last error)."""
    url = f"{args.api}/services"
    rows = _rows(_api("GET", url), url)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(
        f"{'service':12s} {'state':9s} {'alive':5s} {'pid':>7s} {'restarts':>8s} "
        f"{'rate Hz':>7s} {'age s':>6s} {'rejected':>8s}  last error"
    )
    for r in rows:
        st = r.get("last_status") or {}
        counters = st.get("counters") or {}
        print(
            f"{r['name']:12s} {r['state']:9s} {'yes' if r['alive'] else 'no':5s} "
            f"{r['pid'] or '-':>7} {r['restarts']:>8d} {_rate_and_age(st)} "
            f"{counters.get('rejected', 0):>8d}  {st.get('last_error') or ''}"
        )
    return 0


def _rate_and_age(st: dict[str, Any]) -> str:
    """The rate and age columns of one status: ``stale`` for the rate of an old status.

    A status older than ``STATUS_STALE_AFTER`` (three heartbeats missed) says nothing of
    the service's rate now: it is frozen, stopped or starved, or its route is lost.
    """
    age = st.get("age")
    if not isinstance(age, (int, float)):
        return f"{'-':>7s} {'-':>6s}"
    rate = "stale" if age > STATUS_STALE_AFTER else f"{st.get('rate_hz', 0.0):.1f}"
    return f"{rate:>7s} {age:>6.1f}"


def cmd_action(args: argparse.Namespace) -> int:
    """Ask the supervisor to kill, freeze, resume, restart or delay one service."""
    url = f"{args.api}/services/{args.service}/{args.action}"
    query = []
    if args.action == "delay":
        query.append(f"ms={args.ms}")
    if args.action in ("freeze", "delay") and args.seconds is not None:
        query.append(f"seconds={args.seconds}")  # 0 too: the API refuses it, it is no "forever"
    if query:
        url += "?" + "&".join(query)
    row = _rows([_api("POST", url)], url)[0]
    print(f"{row['name']}: {row['state']} (pid {row['pid'] or '-'}, restarts {row['restarts']})")
    return 0


def add_parsers(sub: Any) -> None:
    """``status`` and the five actions, on ``semnav``'s subparsers."""
    st = sub.add_parser("status", help="list services with state, pid, restarts, counters")
    st.add_argument("--api", default=DEFAULT_API)
    st.add_argument("--json", action="store_true")
    st.set_defaults(fn=cmd_status)

    for action in ACTIONS:
        p = sub.add_parser(action, help=f"{action} a service through the supervisor")
        p.add_argument("service")
        p.add_argument("--api", default=DEFAULT_API)
        if action == "delay":
            p.add_argument("--ms", type=int, required=True, help="delay per message, ms")
        if action in ("freeze", "delay"):
            p.add_argument("--seconds", type=float, default=None, help="undo after N s")
        p.set_defaults(fn=cmd_action, action=action)
