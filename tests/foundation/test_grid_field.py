"""GridField: bilinear value, finite-difference gradient, behaviour outside the grid."""

from __future__ import annotations

import numpy as np
import pytest

from services.cbf.compose import build_grid
from services.cbf.config import CbfSettings
from services.foundation.errors import GridFieldError
from services.foundation.grid_field import GridField
from tests.cbf.cbf_fixtures import box_tsdf, field

ORIGIN = np.array([-1.35, 0.4])
RES = 0.05
NY, NX = 30, 40


def _nodes() -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(ORIGIN[0] + np.arange(NX) * RES, ORIGIN[1] + np.arange(NY) * RES)


def _inside_points(rng: np.random.Generator, n: int, inset: float) -> np.ndarray:
    lo = ORIGIN + inset
    hi = ORIGIN + np.array([NX - 1, NY - 1]) * RES - inset
    return rng.uniform(lo, hi, size=(n, 2))


def test_bilinear_is_exact_on_an_affine_field() -> None:
    X, Y = _nodes()
    a, b, c = 0.7, -2.3, 1.9
    f = GridField(ORIGIN, RES, a + b * X + c * Y)
    p = _inside_points(np.random.default_rng(1), 500, 0.0)
    h, grad = f.value_and_gradient(p)
    np.testing.assert_allclose(h, a + b * p[:, 0] + c * p[:, 1], atol=1e-12)
    np.testing.assert_array_equal(h, f.value(p))
    np.testing.assert_array_equal(grad, f.gradient(p))
    assert h.dtype == grad.dtype == np.float64 and grad.shape == (500, 2)
    inner = _inside_points(np.random.default_rng(2), 500, RES / 2)
    np.testing.assert_allclose(f.gradient(inner), np.tile([b, c], (500, 1)), atol=1e-9)


def test_value_at_cell_centres_is_the_cell_value() -> None:
    h = np.random.default_rng(3).normal(size=(NY, NX))
    X, Y = _nodes()
    f = GridField(ORIGIN, RES, h)
    np.testing.assert_allclose(f.value(np.stack([X.ravel(), Y.ravel()], 1)), h.ravel(), atol=1e-12)


def test_gradient_is_exact_for_quadratics() -> None:
    """With the default half-step res/2 the central difference of the bilinear
    interpolant of any quadratic equals the quadratic's gradient."""
    X, Y = _nodes()
    f = GridField(ORIGIN, RES, 0.3 + X - 2 * Y + 1.5 * X**2 - 0.8 * X * Y + 2.5 * Y**2)
    p = _inside_points(np.random.default_rng(4), 1000, RES / 2)
    expected = np.stack([1 + 3 * p[:, 0] - 0.8 * p[:, 1], -2 - 0.8 * p[:, 0] + 5 * p[:, 1]], 1)
    np.testing.assert_allclose(f.gradient(p), expected, atol=1e-9)


def test_gradient_is_the_derivative_of_the_interpolant_within_a_cell() -> None:
    h = np.random.default_rng(5).normal(size=(NY, NX))
    step = RES / 10
    f = GridField(ORIGIN, RES, h, step=step)
    rng = np.random.default_rng(6)
    i = rng.integers(0, NX - 1, 300)
    j = rng.integers(0, NY - 1, 300)
    t = rng.uniform(0.15, 0.85, size=(300, 2))  # p +- step stays in cell (i, j)
    p = ORIGIN + (np.stack([i, j], 1) + t) * RES
    dx = ((1 - t[:, 1]) * (h[j, i + 1] - h[j, i]) + t[:, 1] * (h[j + 1, i + 1] - h[j + 1, i])) / RES
    dy = ((1 - t[:, 0]) * (h[j + 1, i] - h[j, i]) + t[:, 0] * (h[j + 1, i + 1] - h[j, i + 1])) / RES
    np.testing.assert_allclose(f.gradient(p), np.stack([dx, dy], 1), atol=1e-8)


def test_outside_the_grid_holds_the_border_value_with_zero_normal_gradient() -> None:
    X, Y = _nodes()
    f = GridField(ORIGIN, RES, 2.0 * X + 3.0 * Y)
    x_max = ORIGIN[0] + (NX - 1) * RES
    y_mid = ORIGIN[1] + 10.3 * RES
    far = np.array([[x_max + 5.0, y_mid], [x_max + 0.2, y_mid]])
    h, grad = f.value_and_gradient(far)
    np.testing.assert_allclose(h, 2.0 * x_max + 3.0 * y_mid, atol=1e-12)
    np.testing.assert_allclose(grad[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(grad[:, 1], 3.0, atol=1e-9)  # tangential slope kept
    # continuous across the border
    eps = 1e-9
    across = f.value(np.array([[x_max - eps, y_mid], [x_max + eps, y_mid]]))
    assert abs(across[0] - across[1]) < 1e-8
    # beyond a corner: the corner value, zero gradient
    corner = ORIGIN - 1.0
    h_c, g_c = f.value_and_gradient(corner[None, :])
    assert h_c[0] == pytest.approx(2.0 * ORIGIN[0] + 3.0 * ORIGIN[1])
    np.testing.assert_array_equal(g_c, [[0.0, 0.0]])


def test_a_built_grid_reads_cutoff_far_away_and_negative_on_the_object() -> None:
    cfg = CbfSettings()
    f = field(build_grid([box_tsdf((1.0, -0.5), (0.4, 0.4))], cfg))
    h, grad = f.value_and_gradient(np.array([[1.0, -0.5], [40.0, 3.0], [1.0, 0.5]]))
    assert h[0] == pytest.approx(-cfg.bias, abs=1e-6)
    assert h[1] == pytest.approx(cfg.cutoff, abs=1e-6)
    np.testing.assert_array_equal(grad[1], [0.0, 0.0])
    # 0.6 m north of the north face (y = -0.1): 0.45 m from the zero-level band, so
    # h = 3 * 0.45 - 0.75 = 0.6, rising northward with slope lambda_c E[v] = 3
    assert h[2] == pytest.approx(0.6, abs=1e-5)
    np.testing.assert_allclose(grad[2], [0.0, 3.0], atol=1e-4)


def test_single_cell_grid_is_constant() -> None:
    f = GridField([0.0, 0.0], 0.05, [[1.8]])
    h, grad = f.value_and_gradient(np.array([[0.0, 0.0], [3.0, -2.0]]))
    np.testing.assert_array_equal(h, [1.8, 1.8])
    np.testing.assert_array_equal(grad, np.zeros((2, 2)))


@pytest.mark.parametrize(
    ("kwargs", "field_name"),
    [
        ({"origin": [0.0], "resolution": 0.05, "h": np.zeros((2, 2))}, "origin"),
        ({"origin": [0.0, 0.0], "resolution": 0.0, "h": np.zeros((2, 2))}, "resolution"),
        ({"origin": [0.0, 0.0], "resolution": 0.05, "h": np.zeros(4)}, "h must"),
        ({"origin": [0.0, 0.0], "resolution": 0.05, "h": [[0.0, np.nan]]}, "h contains"),
        ({"origin": [0.0, 0.0], "resolution": 0.05, "h": np.zeros((2, 2)), "step": -1.0}, "step"),
    ],
)
def test_bad_grids_are_rejected(kwargs: dict[str, object], field_name: str) -> None:
    with pytest.raises(GridFieldError, match=field_name):
        GridField(**kwargs)  # type: ignore[arg-type]


def test_bad_query_points_are_rejected() -> None:
    f = GridField([0.0, 0.0], 0.05, np.zeros((3, 3)))
    with pytest.raises(GridFieldError, match=r"xy must have shape \(N, 2\)"):
        f.value(np.zeros((4, 3)))
    with pytest.raises(GridFieldError, match="xy contains NaN"):
        f.value_and_gradient(np.array([[0.0, np.nan]]))
