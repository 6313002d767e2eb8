"""What the controller holds of its inputs: each message with when it arrived.

Times are monotonic wall time, s. The grid and path are checked once when they arrive
(a bad one is refused and the previous one kept); what is held has passed.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas.messages import CbfGrid, Path, PoseEstimate
from services.controller.path import PathGeometry
from services.foundation.grid_field import GridField


@dataclass(frozen=True)
class ReceivedPose:
    """A pose and when it arrived (monotonic wall time, s)."""

    msg: PoseEstimate
    received: float


def map_data(grid: CbfGrid) -> tuple[str, int, float, int]:
    """What identifies the map data of a grid: the library it was built from."""
    return (grid.library_source, grid.library_seq, grid.library_stamp, grid.library_frame_seq)


@dataclass(frozen=True)
class ReceivedGrid:
    """A grid, its sampler, when it arrived and when its map data first arrived.

    Times are monotonic wall time, s: a grid re-sent or rebuilt from the same library
    keeps the data's time.
    """

    msg: CbfGrid
    field: GridField
    received: float
    data_received: float

    @classmethod
    def of(cls, grid: CbfGrid, now: float, previous: ReceivedGrid | None) -> ReceivedGrid:
        """``grid`` received at ``now`` after ``previous``; raises GridFieldError if bad."""
        # GridField copies h to float64 and checks it is finite, which CbfGrid/2's codec
        # already guarantees. Kept: sampling the float32 array directly gives bit-equal
        # values and gradients (measured), but GridField is the foundation's, shared with
        # callers of unchecked arrays, and the MPC's last bits depend on the memory
        # alignment of its inputs, so fewer copies can still move a lockstep run's bits.
        field = GridField(grid.origin, grid.resolution, grid.h)
        same_data = previous is not None and map_data(previous.msg) == map_data(grid)
        data_received = previous.data_received if previous is not None and same_data else now
        return cls(grid, field, now, data_received)

    def map_age(self, pose: PoseEstimate, now: float) -> float:
        """Age of the map data (the library the grid was built from) for ``pose``, s.

        One clock for both: the larger of its simulation age (the pose's stamp minus
        ``library_stamp``) and the wall time since that data first arrived.
        """
        return max(pose.stamp - self.msg.library_stamp, now - self.data_received)

    def stale_map_reason(self, age: float, grid_timeout: float) -> str:
        """Why this grid stops the robot with ``stale_map`` (``age`` in s), for the status."""
        g = self.msg
        if g.degraded is not None:
            return (
                f"stale_map: grid {g.seq} not built from the newest library: cbf "
                f"degraded: {g.degraded}"
            )
        return (
            f"stale_map: map data {age:.2f} s old (library {g.library_seq} of "
            f"frame {g.library_frame_seq}, t = {g.library_stamp:.2f} s) > "
            f"grid_timeout {grid_timeout} s"
        )


@dataclass(frozen=True)
class ReceivedPath:
    """A path, its geometry (None unless status ok) and when it arrived (monotonic, s)."""

    msg: Path
    geometry: PathGeometry | None
    received: float

    @classmethod
    def of(cls, path: Path, now: float) -> ReceivedPath:
        """``path`` received at ``now``; raises ControllerError if an ok path is bad."""
        geometry = PathGeometry.of(path.waypoints) if path.status == "ok" else None
        return cls(path, geometry, now)
