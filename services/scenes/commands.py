"""``semnav scenes``: seeded, solvable scenario files of one family (argument parsing)."""

from __future__ import annotations

import argparse
from typing import Any


def cmd_scenes(args: argparse.Namespace) -> int:
    """Write ``args.count`` scenes of ``args.family`` into ``args.out``, print their paths."""
    from pathlib import Path

    from services.scenes import SceneGenerationError, write_scenes

    try:
        paths = write_scenes(args.family, args.count, args.seed, Path(args.out))
    except SceneGenerationError as exc:
        raise SystemExit(f"semnav scenes: {exc}") from None
    for p in paths:
        print(p)
    return 0


def add_parsers(sub: Any) -> None:
    """``scenes``, on ``semnav``'s subparsers."""
    sc = sub.add_parser("scenes", help="generate seeded, solvable scenario files")
    sc.add_argument("--family", required=True, help="aisle | gap | push | clutter | dead_end")
    sc.add_argument("--count", type=int, default=1)
    sc.add_argument("--seed", type=int, default=0)
    sc.add_argument("--out", default="scenes", help="directory for <family>-<seed>-<k>.toml")
    sc.set_defaults(fn=cmd_scenes)
