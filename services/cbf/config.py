"""Typed settings of the cbf service (docs/math.md section 2; paper parameters as defaults)."""

from __future__ import annotations

from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator


class CbfSettings(BaseModel):
    """Parameters of the object-aware CBF grid.

    Rule for unobserved space (see ``services.cbf.compose``): voxels with weight 0 are
    ignored everywhere, so they neither create obstacle surface nor clear it. A grid
    cell that no object observes in the height band gets no surface and therefore
    ``h = cutoff`` unless it lies near some observed surface. The inside of an object
    never comes out safe: a cell whose band contains an observed negative distance, or
    that is enclosed by the object's own surface cells, counts as part of the object's
    zero-level set, so ``h = -[lambda_s (1 - s) + s] b < 0`` there.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    mode: Literal["semantic", "geometric"] = "semantic"
    """semantic: slope lambda_c E[v] and bias [lambda_s (1-s) + s] b per object (the paper's
    object-aware CBF); geometric: slope 1 and bias b for every object (the paper's non-semantic
    baseline)."""
    theta_z: float = Field(default=1.0, gt=0.0, le=5.0)
    """Top of the traversable height band, m: TSDF layers with 0 < z <= theta_z enter the 2.5D map.
    The paper gives no value; 1.0 m covers a 0.5 m-diameter base with its RGB-D camera mast, so
    anything the robot can hit is included."""
    theta_zero: float = Field(default=0.15, gt=0.0, le=1.0)
    """Zero-level threshold, m: cells with 2.5D |TSDF| <= theta_zero are obstacle surface. The
    mapper's truncation distance must exceed it."""
    cutoff: float = Field(default=1.8, gt=0.0, le=100.0)
    """Cutoff theta_cutoff of h (units of h)."""
    bias: float = Field(default=0.75, ge=0.0, le=10.0)
    """Bias b, m."""
    lambda_c: float = Field(default=3.0, gt=0.0, le=100.0)
    """Consistency factor lambda_c (slope scale)."""
    lambda_s: float = Field(default=2.0, gt=0.0, le=100.0)
    """Stationarity factor lambda_s: bias multiplier for likely-dynamic objects."""
    resolution: float = Field(default=0.05, gt=0.0, le=1.0)
    """Cell size of the 2D grid, m."""
    margin: float = Field(default=3.0, gt=0.0, le=50.0)
    """Grid extent beyond the xy footprint of every object's voxel grid, m. Must reach the cutoff
    contour of a slope-1 object, theta_zero + cutoff + bias (2.70 m with the paper's values), so the
    geometric CBF and every semantic object with lambda_c E[v] >= 1 (>= 1.2 for s = 0) reach the
    cutoff inside the grid. Beyond the grid the sampler holds the border value."""
    max_cells: int = Field(default=4_000_000, gt=0)
    """Largest accepted 2D grid, cells (4e6 = 100 m x 100 m at 5 cm)."""
    max_object_voxels: int = Field(default=16_000_000, gt=0)
    """Largest accepted TSDF of one object, voxels."""
    max_voxel_size: float = Field(default=1.0, gt=0.0)
    """Largest accepted voxel size of an object TSDF, m."""

    @model_validator(mode="after")
    def _margin_fits_cutoff_contour(self) -> Self:
        reach = self.theta_zero + self.cutoff + self.bias
        if self.margin < reach:
            raise ValueError(
                f"margin={self.margin} m must be >= theta_zero + cutoff + bias = {reach:.3f} m "
                "so that the cutoff contour of a slope-1 object fits inside the grid"
            )
        return self
