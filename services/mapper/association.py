"""Segment-to-object association: Hungarian assignment on centroid distance and class.

cost = weight_centroid * d + weight_semantic * [class differs], where d is the distance
from the segment's centroid to the object's extent (the axis-aligned box of its surface
voxels, 0 inside it) plus 1e-3 times the centroid-to-centroid distance as a tie-break.
For a compact object d is about the centroid distance of POCD; for a wall seen a piece at
a time it stays small, where the distance between the piece's centroid and the whole
wall's centroid would exceed the gate. Pairs with d above the gate are not allowed, and
assignments costing more than the cutoff are dropped, so with the default weights a
segment never matches an object of another class.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.foundation.arrays import FloatArray

_TIE_BREAK = 1e-3
_FORBIDDEN = 1e9


@dataclass(frozen=True)
class Candidate:
    """What association needs to know of a mapped object (world frame, metres)."""

    class_name: str
    centroid: FloatArray
    """(3,) centre of the object's surface."""
    lower: FloatArray
    """(3,) lower corner of its surface's axis-aligned box."""
    upper: FloatArray
    """(3,) upper corner."""


@dataclass(frozen=True)
class Query:
    """What association needs to know of a segment."""

    class_name: str
    centroid: FloatArray
    """(3,) world frame, metres."""


def association_distance(query: Query, candidate: Candidate) -> float:
    """Gate distance d (metres) between a segment and an object, as in the module doc."""
    c = query.centroid
    outside = np.maximum(candidate.lower - c, 0.0) + np.maximum(c - candidate.upper, 0.0)
    to_box = float(np.linalg.norm(outside))
    to_centroid = float(np.linalg.norm(c - candidate.centroid))
    return to_box + _TIE_BREAK * to_centroid


def cost_matrix(
    queries: Sequence[Query],
    candidates: Sequence[Candidate],
    weight_centroid: float,
    weight_semantic: float,
    gate: float,
) -> tuple[FloatArray, np.ndarray]:
    """Costs (Q, C) and the allowed mask (gate passed and same class)."""
    cost = np.full((len(queries), len(candidates)), _FORBIDDEN)
    allowed = np.zeros((len(queries), len(candidates)), dtype=bool)
    for qi, query in enumerate(queries):
        for ci, cand in enumerate(candidates):
            d = association_distance(query, cand)
            mismatch = 0.0 if query.class_name == cand.class_name else 1.0
            cost[qi, ci] = weight_centroid * d + weight_semantic * mismatch
            allowed[qi, ci] = d <= gate and mismatch == 0.0
    return cost, allowed


def associate(
    queries: Sequence[Query],
    candidates: Sequence[Candidate],
    weight_centroid: float = 1.0,
    weight_semantic: float = 1000.0,
    gate: float = 0.9,
    cutoff: float = 3.6,
) -> list[tuple[int, int]]:
    """Optimal one-to-one matches as (query index, candidate index), sorted by query.

    Never matches across classes, beyond the gate, or above the cutoff cost.
    """
    if not queries or not candidates:
        return []
    cost, allowed = cost_matrix(queries, candidates, weight_centroid, weight_semantic, gate)
    solve_cost = np.where(allowed, cost, _FORBIDDEN)
    rows, cols = linear_sum_assignment(solve_cost)
    matches = [
        (int(r), int(c))
        for r, c in zip(rows, cols, strict=True)
        if allowed[r, c] and cost[r, c] <= cutoff
    ]
    return sorted(matches)
