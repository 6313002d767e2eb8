"""Hungarian association: gate, cutoff, class, extent-based distance."""

from __future__ import annotations

import numpy as np

from services.mapper.association import Candidate, Query, associate, association_distance


def _cand(cls: str, c: tuple[float, float, float], half: float = 0.25) -> Candidate:
    centre = np.array(c, dtype=float)
    return Candidate(cls, centre, centre - half, centre + half)


def _q(cls: str, c: tuple[float, float, float]) -> Query:
    return Query(cls, np.array(c, dtype=float))


def test_never_matches_across_classes() -> None:
    cands = [_cand("drawer_static", (0, 0, 0))]
    assert associate([_q("drawer_wheeled", (0, 0, 0))], cands) == []
    # even with a zero semantic weight the class rule holds
    assert associate([_q("drawer_wheeled", (0, 0, 0))], cands, weight_semantic=0.0) == []


def test_gate_and_cutoff() -> None:
    cands = [_cand("chair", (0, 0, 0), half=0.0)]
    assert associate([_q("chair", (0.89, 0, 0))], cands) == [(0, 0)]
    assert associate([_q("chair", (0.91, 0, 0))], cands) == []
    # a cutoff below the cost drops the match
    assert associate([_q("chair", (0.5, 0, 0))], cands, cutoff=0.4) == []


def test_hungarian_is_globally_optimal() -> None:
    # greedy (segment 0 first) would take candidate 0 and leave segment 1 unmatched
    cands = [_cand("cart", (0.0, 0, 0), 0.0), _cand("cart", (0.8, 0, 0), 0.0)]
    queries = [_q("cart", (0.3, 0, 0)), _q("cart", (-0.5, 0, 0))]
    assert associate(queries, cands) == [(0, 1), (1, 0)]


def test_distance_to_extent_for_long_objects() -> None:
    wall = Candidate(
        "wall", np.array([3.0, 0.0, 0.5]), np.array([0, -0.05, 0]), np.array([6, 0.05, 1])
    )
    piece = _q("wall", (0.5, 0.0, 0.5))  # 2.5 m from the wall's centre, on the wall
    assert association_distance(piece, wall) < 0.01
    assert associate([piece], [wall]) == [(0, 0)]
    # side-by-side same-class objects: each segment goes to the one it lies in
    a, b = _cand("cart", (0, 0, 0)), _cand("cart", (0.55, 0, 0))
    assert associate([_q("cart", (0.56, 0, 0)), _q("cart", (0.01, 0, 0))], [a, b]) == [
        (0, 1),
        (1, 0),
    ]
