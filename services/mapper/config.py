"""Typed settings of the mapper (POCD defaults, adapted to the simulator's sensor)."""

from __future__ import annotations

from pathlib import Path
from typing import Self, TypeVar

from pydantic import BaseModel, ConfigDict, Field, model_validator

#: Zero-level threshold of the CBF (docs/math.md section 2); the TSDF truncation must exceed it.
CBF_THETA_ZERO = 0.15  # m


LIVE_KEYS = frozenset(
    {
        # consistency filter
        "tau",
        "delta_max",
        "theta_stat",
        "min_updates_before_pruning",
        "prior",
        "counter_cap",
        "k_semantic",
        "forced_delta",
        "forced_tau",
        # forced-outlier visibility
        "visible_min_fraction",
        "visible_min_voxels",
        "occlusion_margin",
        # association
        "weight_centroid",
        "weight_semantic",
        "centroid_gate",
        "cutoff_cost",
    }
)
"""Top-level settings a SettingsUpdate may change at runtime (``prior`` with its sub-keys)."""


_View = TypeVar("_View", bound=BaseModel)


def _view(model: type[_View], source: BaseModel, **renames: str) -> _View:
    """``model`` built from the same-named fields of ``source``.

    ``renames`` maps a field of ``model`` to the field of ``source`` it is taken from.
    """
    return model(**{name: getattr(source, renames.get(name, name)) for name in model.model_fields})


class PriorSettings(BaseModel):
    """Gaussian-Beta prior of a newly spawned object (docs/math.md section 1)."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    mu: float = 0.0
    """Prior mean of the geometric change l, metres."""
    sigma: float = Field(0.5, gt=0.0)
    """Prior standard deviation of l, metres."""
    alpha: float = Field(2.0, gt=0.0)
    """Prior Beta alpha (consistent counts)."""
    beta: float = Field(1.0, gt=0.0)
    """Prior Beta beta (inconsistent counts)."""


class TsdfGeometry(BaseModel):
    """What one object's TSDF volume is built with (a view of :class:`MapperSettings`).

    No defaults here: they are the fields of :class:`MapperSettings`
    (:attr:`MapperSettings.tsdf`), or what a snapshot stored for an object.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    voxel_size: float = Field(gt=0.0)
    """voxel edge, metres"""
    truncation: float = Field(gt=0.0)
    """truncation distance, metres"""
    truncation_behind: float = Field(gt=0.0)
    """band fused behind a surface, metres"""
    max_weight: float = Field(gt=0.0)
    """cap on a voxel's integration weight"""
    freeze_weight: float = Field(ge=1.0)
    """observations freezing a reference voxel"""
    max_voxels: int = Field(gt=0)
    """largest grid the volume may grow to, voxels"""


class MapperSettings(BaseModel):
    """Everything the mapper core can be tuned with. Lengths in metres."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    # --- consistency filter (POCD) ---
    tau: float = Field(0.03, gt=0.0, le=1.0)
    """Frame-to-frame spread of Delta for an unchanged object, metres (a steady bias is absorbed by
    the filter's mean mu). Delta averages the TSDF residual over about a thousand points, so the
    per-point depth noise (0.01 m, or 0.01 m per metre of range) averages out to millimetres; what
    remains is view dependent: the quantisation of 5 cm voxels (about 1 cm as the view changes) and
    localisation error (1-2 cm), together about 2-3 cm. A 0.5 m displacement gives Delta of about
    0.2 m, some 7 tau away, so mu cannot drift to it. POCD's 0.2 m was tuned for a RealSense with
    SLAM drift in a warehouse."""
    delta_max: float = Field(4.0, gt=0.0)
    """Half-width of the uniform outlier density U(Delta), metres."""
    theta_stat: float = Field(0.4, ge=0.0, le=1.0)
    """Objects with E[v] below this are removed."""
    min_updates_before_pruning: int = Field(2, ge=0)
    """An object is pruned only after more than this many updates."""
    prior: PriorSettings = Field(default_factory=PriorSettings)
    """Prior of spawned objects."""
    counter_cap: float = Field(25.0, gt=1.0)
    """Cap on max(alpha, beta); both are scaled down to keep E[v]."""
    k_semantic: float = Field(3.0, ge=0.0)
    """Weight k of the semantic evidence when it applies (table)."""
    forced_delta: float = 100.0
    """Delta of the forced outlier update (POCD's released code), metres."""
    forced_tau: float = Field(1e-5, gt=0.0)
    """tau of the forced outlier update, metres."""

    # --- association ---
    weight_centroid: float = Field(1.0, ge=0.0)
    """Association cost per metre of centroid distance."""
    weight_semantic: float = Field(1000.0, ge=0.0)
    """Association cost of a class mismatch (never matched)."""
    centroid_gate: float = Field(0.9, gt=0.0)
    """Largest centroid distance that may be associated, metres."""
    cutoff_cost: float = Field(3.6, gt=0.0)
    """Assignments costing more than this are dropped."""

    # --- TSDF ---
    voxel_size: float = Field(0.05, gt=0.0, le=1.0)
    """TSDF voxel edge, metres."""
    truncation: float = Field(0.25, gt=0.0)
    """TSDF truncation distance, metres; a whole number of voxels (default 5) and above the CBF's
    theta_zero = 0.15 m, or every observed voxel would count as surface."""
    truncation_behind: float = Field(0.1, gt=0.0)
    """How far behind a measured surface voxels are fused as inside, metres (<= truncation). Short,
    because a ray crossing a box's corner is inside it only briefly; the CBF needs only the outside
    band."""
    grid_padding: float = Field(0.35, ge=0.0)
    """Free-space margin kept around an object's points in its grid, metres; observed free space
    there is what reveals a moved object."""
    max_weight: float = Field(64.0, gt=0.0)
    """Cap on the per-voxel integration weight (adaptivity)."""
    freeze_weight: float = Field(10.0, ge=1.0)
    """Observations after which a voxel of an object's reference reconstruction (what Delta is
    measured against) stops changing; the live map keeps averaging."""
    max_voxels_per_object: int = Field(4_000_000, gt=0)
    """Largest grid an object may grow to, voxels."""
    depth_range: float = Field(3.0, gt=0.0)
    """Depth beyond this is ignored, metres."""
    min_segment_points: int = Field(50, ge=1)
    """Segments with fewer points within depth_range are ignored (no spawn, no update)."""
    min_delta_points: int = Field(50, ge=1)
    """Least points for Delta's forward term to count."""
    min_delta_voxels: int = Field(10, ge=1)
    """Least visible surface voxels for Delta's reverse term to count."""
    max_delta_points: int = Field(1500, ge=10)
    """Segment points used for Delta (evenly strided), count."""

    # --- forced outlier visibility ---
    visible_min_fraction: float = Field(0.3, gt=0.0, le=1.0)
    """An unassociated object gets the forced outlier update when at least this fraction of its
    surface voxels is visible (in frustum, in range, not occluded)."""
    visible_min_voxels: int = Field(20, ge=1)
    """... and at least this many surface voxels are visible."""
    occlusion_margin: float = Field(0.1, ge=0.0)
    """A surface voxel counts as occluded when the measured depth at its pixel is nearer than its
    depth by more than this, metres."""

    # --- persistence ---
    snapshot_every: int = Field(50, ge=1)
    """Write a whole snapshot every this many integrated frames; the journal holds the inputs in
    between."""
    snapshot_path: Path = Field(Path("var/mapper/library.msgpack"))
    """Snapshot file (written atomically), relative to the working directory unless absolute; its
    journal is the same name with '.journal' appended. Restored on start only when it belongs to
    this run (run_id): a restart after a crash."""
    journal: bool = True
    """Journal every input between snapshots, so that a killed mapper comes back with everything but
    at most the frame it was integrating."""
    run_id: str = Field("", max_length=128)
    """Id of this stack start: snapshots and journal carry it, and a restarting mapper restores only
    its own run's. Empty: the supervisor's SEMNAV_STACK_ID (one per stack start, the same for every
    restart); none when not under a supervisor (every start is a new run)."""
    scenario: str = Field("", max_length=200)
    """Identity of the scenario mapped (schemas.snapshot.scenario_identity, given by whoever starts
    the stack; empty: unknown). Written into snapshots; a resume from a snapshot of another scenario
    is refused."""
    resume_from: Path | None = None
    """Start from this snapshot of an earlier run (and its journal) instead of an empty map; it must
    be of the same scenario. Without it a new run starts empty."""

    # --- bus shell ---
    key_every: int = Field(20, ge=1, le=100_000)
    """A key library (every object's TSDF) every this many libraries, count; in between,
    ObjectLibrary/2 deltas carry only the TSDFs that changed. 1: every library is a key library."""
    observation_queue: int = Field(16, ge=1, le=1024)
    """Observations buffered while the loop is busy, count. In lockstep one is in flight; in
    realtime a loop that falls behind drops the oldest (counted)."""

    @property
    def tsdf(self) -> TsdfGeometry:
        """The geometry of a newly spawned object's TSDF volume."""
        return _view(TsdfGeometry, self, max_voxels="max_voxels_per_object")

    @model_validator(mode="after")
    def _check_truncation(self) -> Self:
        n_voxels = self.truncation / self.voxel_size
        if abs(n_voxels - round(n_voxels)) > 1e-6 or round(n_voxels) < 1:
            raise ValueError(
                f"truncation ({self.truncation} m) must be a whole number of voxels "
                f"(voxel_size {self.voxel_size} m)"
            )
        if self.truncation_behind > self.truncation:
            raise ValueError(
                f"truncation_behind ({self.truncation_behind} m) must not exceed truncation "
                f"({self.truncation} m)"
            )
        if self.truncation <= CBF_THETA_ZERO:
            raise ValueError(
                f"truncation ({self.truncation} m) must exceed the CBF theta_zero "
                f"({CBF_THETA_ZERO} m)"
            )
        return self
