"""Typed settings of the perception service.

Defaults follow the paper's simulation setting: ground-truth masks, POCD's depth cutoff
theta_depth = 3 m for observations, localisation on likely-static structure only.
"""

from __future__ import annotations

from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, field_validator, model_validator

from schemas.classes import (
    SHIPPED,
    ClassTable,
    ClassTableError,
    UnknownClassError,
    load_class_table,
)

RGB = tuple[float, float, float]


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


def _check_rgb(value: RGB, field: str) -> RGB:
    if not all(0.0 <= c <= 1.0 for c in value):
        raise ValueError(f"{field}: every channel must be in [0, 1], got {list(value)}")
    if sum(value) <= 0.0:
        raise ValueError(f"{field}: black has no chromaticity, got {list(value)}")
    return value


class ColorClass(_Settings):
    """One row of the colour segmenter's table: a surface colour and the class it means."""

    color: RGB
    """r, g, b in [0, 1] as in the scenario files"""
    class_name: str = Field(min_length=1, max_length=64)
    """a class of the class table in use (checked against it by PerceptionSettings)"""

    @field_validator("color")
    @classmethod
    def _color(cls, value: RGB) -> RGB:
        return _check_rgb(value, "color")


def class_color_rows(table: ClassTable) -> list[ColorClass]:
    """The colour rows a class table implies: every class's colour and further colours."""
    return [
        ColorClass(color=c, class_name=name)
        for name, info in table.items()
        for c in (info.default_color, *info.colors)
    ]


class ColorSegmenterSettings(_Settings):
    """The ``color`` segmenter: class from colour, instances from depth connectivity.

    Pixels are compared by chromaticity ``rgb / (r + g + b)``, which the renderer's
    diffuse shading does not change; a pixel takes the class of the nearest table
    colour within ``max_chroma_distance``. Floor pixels (below ``floor_height`` or of a
    floor colour) are never objects.
    """

    table: list[ColorClass] = Field(default_factory=list)
    """colour -> class rows on top of the class table's own (every class's color and colors);
    `semnav run` and `semnav up --scenario` put the scenario's custom object colours here"""
    floor_colors: list[RGB] = Field(default_factory=lambda: [(0.45, 0.45, 0.47)])
    """colours that are floor, not objects (the simulator's floor)"""
    max_chroma_distance: float = Field(0.05, gt=0.0, le=1.0)
    """largest chromaticity distance of a match, 1"""
    min_brightness: float = Field(0.05, ge=0.0, lt=1.0)
    """darker pixels (max channel, [0,1]) are not classified"""
    floor_height: float = Field(0.03, ge=0.0, le=0.5)
    """points below this height (world z) are floor, m"""
    depth_jump: float = Field(0.05, gt=0.0, le=2.0)
    """neighbouring pixels farther apart in depth are not connected: depth_jump +
    depth_jump_relative * depth, m"""
    depth_jump_relative: float = Field(0.03, ge=0.0, le=1.0)
    """depth-proportional part of the jump, 1"""
    min_component_pixels: int = Field(20, ge=1, le=100_000)
    """smaller connected components are dropped, px"""

    @field_validator("floor_colors")
    @classmethod
    def _floor(cls, value: list[RGB]) -> list[RGB]:
        return [_check_rgb(v, "floor_colors") for v in value]


class IcpSettings(_Settings):
    """SE(2) point-to-plane ICP of the frame's likely-static points on the static map."""

    max_range: float = Field(10.0, gt=0.1, le=100.0)
    """pixels deeper than this are not used to localise, m. A cutoff inside the sensor's range
    biases the surfaces that straddle it (pixels are kept on their noisy depth, so the kept ones are
    nearer on average: about 1 cm per frame at 1 cm noise, which the map accumulates), so the
    default is the simulator's far plane: every return"""
    min_height: float = Field(0.05, ge=0.0, le=2.0)
    """points lower than this (floor) are not used, m"""
    max_height: float = Field(2.0, gt=0.0, le=10.0)
    """points higher than this are not used, m"""
    cell_size: float = Field(0.05, gt=0.005, le=1.0)
    """source points are averaged per 2D cell, m"""
    block_rows: int = Field(16, ge=1, le=64)
    """source pixels are first averaged per block of this many rows (and block_cols columns),
    edge-preserving (services/perception/decimate.py): depth noise shrinks by sqrt(pixels) before
    the 2D cells; 1 x 1 = off"""
    block_cols: int = Field(1, ge=1, le=64)
    """columns of a source block, px; 1 keeps the horizontal resolution, which far walls need (at 2
    columns a 160 px image loses their normals)"""
    block_tolerance: float = Field(0.1, gt=0.0, le=2.0)
    """a block averages its pixels within this of its median depth (the rest belong to another
    surface), m"""
    block_min_pixels: int = Field(3, ge=1, le=4096)
    """blocks with fewer such pixels are dropped"""
    max_iterations: int = Field(15, ge=1, le=200)
    """Gauss-Newton iterations"""
    max_correspondence: float = Field(0.25, gt=0.0, le=5.0)
    """nearest map point farther than this: no match, m"""
    coarse_correspondence: float = Field(0.75, gt=0.0, le=10.0)
    """when too few points match at the prediction, a coarse registration matches up to this far,
    then a fine one refines it; <= max_correspondence turns the retry off, m"""
    max_normal_angle: float = Field(0.5, gt=0.0, le=1.6)
    """a match whose source and map normals differ by more than this is dropped (corners, other
    faces); >= pi/2 turns the check off, rad"""
    huber: float = Field(0.02, gt=0.0, le=1.0)
    """Huber width of the residual, m"""
    outlier_sigmas: float = Field(3.0, gt=0.5, le=20.0)
    """matches beyond this many robust sigmas are dropped"""
    min_matches: int = Field(25, ge=3, le=100_000)
    """fewer inlier matches: fall back to odometry"""
    min_overlap: float = Field(0.3, ge=0.0, le=1.0)
    """fewer inliers per source point: fall back, 1"""
    degeneracy_threshold: float = Field(0.02, gt=0.0, lt=1.0)
    """a direction whose mean information per match (unit normals; rotation scaled by lever_arm) is
    below this is not corrected, 1"""
    lever_arm: float = Field(1.0, gt=0.0, le=10.0)
    """length that makes rotation comparable to translation in the degeneracy check, m"""
    point_sigma: float = Field(0.03, gt=0.0, le=1.0)
    """effective noise of one match (sensor and map), weighs the matches against the odometry prior,
    m"""
    prior_translation: float = Field(0.02, gt=0.0, le=10.0)
    """std of the odometry prediction's error per frame, each of x and y, m"""
    prior_rotation: float = Field(0.02, gt=0.0, le=3.2)
    """std of the odometry prediction's heading error per frame, rad"""
    max_translation_step: float = Field(0.3, gt=0.0, le=10.0)
    """a correction that moves the pose more than this from the odometry prediction in one frame is
    rejected, m"""
    max_rotation_step: float = Field(0.2, gt=0.0, le=3.2)
    """same for heading, rad"""
    tolerance: float = Field(1e-4, gt=0.0, le=0.1)
    """stop when a step is smaller (m, and rad)"""

    @model_validator(mode="after")
    def _heights(self) -> Self:
        if self.max_height <= self.min_height:
            raise ValueError(
                f"max_height: {self.max_height} must exceed min_height {self.min_height}"
            )
        return self


class StaticMapSettings(_Settings):
    """The static map: footprint (2D cells) of the likely-static structure seen so far."""

    cell_size: float = Field(0.05, gt=0.005, le=1.0)
    """cell side, m"""
    max_cells: int = Field(40_000, ge=100, le=5_000_000)
    """the least recently seen cells go beyond this"""
    max_weight: int = Field(20, ge=1, le=10_000)
    """a cell's mean keeps adapting: frames it averages, 1"""
    unregistered_margin: float = Field(0.5, gt=0.0, le=10.0)
    """a frame that was not registered (its pose is the odometry prediction) adds only its points
    farther than this from every cell: it extends the map into unseen space but never blurs what is
    mapped, m"""
    normal_radius: float = Field(0.16, gt=0.0, le=2.0)
    """neighbours within this fit a cell's normal, m"""
    max_flatness: float = Field(0.1, gt=0.0, le=1.0)
    """cells whose neighbourhood is less line-like (smaller / larger eigenvalue above this) have no
    normal and are not matched, 1"""


class PerceptionSettings(_Settings):
    """Everything the perception service needs."""

    segmenter: Literal["ground_truth", "color"] = "ground_truth"
    """ground_truth: the simulator's masks (the paper's simulation); color: class from colour,
    instances from depth connectivity (its real robot)"""
    depth_cutoff: float = Field(3.0, gt=0.0, le=50.0)
    """observations ignore deeper pixels (POCD theta_depth), m"""
    voxel_size: float = Field(0.05, gt=0.0, le=1.0)
    """segment points are averaged per voxel, m"""
    min_segment_points: int = Field(10, ge=1, le=1_000_000)
    """segments with fewer points (after voxels) are dropped"""
    localise: bool = True
    """False: the pose is the raw odometry"""
    use_all_points: bool = False
    """ablation: also localise on likely-dynamic points (the paper does not)"""
    classes: str | None = Field(None, min_length=1)
    """class table file (TOML, schemas/classes.py) that adds classes and their stationarity to the
    shipped table; None = the shipped table"""
    color: ColorSegmenterSettings = Field(default_factory=ColorSegmenterSettings)
    icp: IcpSettings = Field(default_factory=IcpSettings)
    static_map: StaticMapSettings = Field(default_factory=StaticMapSettings)
    _table: ClassTable = PrivateAttr(default=SHIPPED)

    @model_validator(mode="after")
    def _class_table(self) -> Self:
        try:
            table = load_class_table(self.classes)
        except ClassTableError as exc:
            raise ValueError(f"classes: {exc}") from None
        for i, row in enumerate(self.color.table):
            if row.class_name not in table:
                raise ValueError(
                    f"color.table[{i}].class_name: {UnknownClassError(row.class_name, table)}"
                )
        self._table = table
        return self

    @property
    def class_table(self) -> ClassTable:
        """The class table in use (``classes``, else the shipped one)."""
        return self._table

    def color_rows(self) -> list[ColorClass]:
        """The colour segmenter's reference rows.

        The colour segmenter's references: the class table's colours, then
        ``color.table``.
        """
        return [*class_color_rows(self._table), *self.color.table]
