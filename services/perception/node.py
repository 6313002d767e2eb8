"""The perception service's bus shell: frames in; pose and observations out.

For every frame taken from ``sim/frame`` it publishes a PoseEstimate (always, also for a
frame it cannot use: then the odometry prediction with ``localisation = "odometry"``, so
that a lockstep loop never stalls) and, when the frame has usable depth, an Observations
message; both carry the frame's ``stamp`` and ``frame_seq``. Frames are latest-wins: in
lockstep there is one in flight; in realtime a slow perception skips to the newest frame
(counted as ``frames_skipped``).

Status counters: ``frames``, ``localisation.registered|odometry``, ``reason.<reason>``
(see ``services.perception.localise.REASONS``, plus ``localisation_off``, ``no_camera``,
``bad_depth``, ``error``), ``issue.<issue>`` (input problems, e.g. ``issue.nan_depth``,
``issue.unknown_class``), ``input_rejected`` (an issue with a detail, e.g. an unknown
class's name or a bad image shape, logged once per distinct issue), ``settings_applied``,
``settings_rejected``. The state is ``degraded`` while the newest frame had input
problems, else ``running``.

Live settings: ``settings/perception`` (SettingsUpdate/1, dotted keys as ``--set``),
through :class:`services.runtime.LiveSettings`: validated strictly, applied
all-or-nothing; the static map survives unless its own settings change.
"""

from __future__ import annotations

import threading

from schemas.keys import OBSERVATIONS, POSE, SIM_FRAME
from schemas.messages import (
    Frame,
    ObservationCamera,
    Observations,
    Pose,
    PoseEstimate,
    Segment,
)
from services.bus import Bus, Latest
from services.foundation.camera import PinholeCamera
from services.foundation.errors import CameraError
from services.foundation.se2 import Pose2
from services.perception.config import PerceptionSettings
from services.perception.core import FrameInput, Perception, PerceptionResult
from services.perception.errors import FrameError, PerceptionError
from services.runtime import ReactiveNode, start_node


def frame_input(msg: Frame) -> FrameInput:
    """The core's view of a wire Frame."""
    try:
        camera = PinholeCamera.of(msg.camera)
    except CameraError as exc:
        raise FrameError(str(exc)) from None
    o = msg.odometry
    return FrameInput(
        stamp=msg.stamp,
        odometry=Pose2(o.x, o.y, o.theta),
        camera=camera,
        depth=msg.depth,
        rgb=msg.rgb,
        instance=msg.instance,
        instances={i.instance_id: i.class_name for i in msg.instances},
    )


def pose_message(frame: Frame, pose: Pose2, registered: bool) -> PoseEstimate:
    """The PoseEstimate of ``frame`` (stamp and frame_seq of the frame)."""
    return PoseEstimate(
        stamp=frame.stamp,
        frame_seq=frame.frame_seq,
        x=pose.x,
        y=pose.y,
        theta=pose.theta,
        localisation="registered" if registered else "odometry",
    )


def observations_message(frame: Frame, result: PerceptionResult) -> Observations | None:
    """The Observations of ``frame``, or None when the result has no observation."""
    obs = result.observation
    if obs is None:
        return None
    p = result.pose
    return Observations(
        stamp=frame.stamp,
        frame_seq=frame.frame_seq,
        pose=Pose(x=p.x, y=p.y, theta=p.theta),
        # the frame's camera (every CameraInfo field as received) with its estimated pose
        camera=ObservationCamera(**dict(frame.camera), T_world_camera=obs.T_world_camera),
        depth=obs.depth,
        instance=obs.instance,
        segments=[
            Segment(
                instance_id=s.instance_id,
                class_name=s.class_name,
                stationarity=s.stationarity,
                points=s.points,
                centroid=[float(v) for v in s.centroid],
            )
            for s in obs.segments
        ],
    )


class PerceptionNode(ReactiveNode[PerceptionSettings]):
    """Owns the core, the subscriptions and the publishers; ``run`` is the service loop."""

    def __init__(self, bus: Bus, settings: PerceptionSettings) -> None:
        super().__init__(bus, settings)
        self.core = Perception(settings)
        self.frames: Latest[Frame] = bus.latest(SIM_FRAME)
        self.pub_pose = bus.publisher(POSE)
        self.pub_obs = bus.publisher(OBSERVATIONS)

    def describe(self) -> str:
        """The start-up line of the log."""
        s = self.settings
        points = " (all points)" if s.use_all_points else ""
        return (
            f"segmenter {s.segmenter}, depth cutoff {s.depth_cutoff:.1f} m, "
            f"localise {s.localise}{points}"
        )

    def handle(self, frame: Frame) -> PoseEstimate:
        """Process one frame and publish its pose (always) and observations (if any)."""
        status = self.bus.status
        status.count("frames")
        try:
            result = self.core.process(frame_input(frame))
        except PerceptionError as exc:  # nothing usable, not even the odometry
            status.error("frame", exc)
            return self._fallback(frame, "error")
        except Exception as exc:  # a bug must not stall the loop: publish odometry
            status.error("process", exc)
            return self._fallback(frame, "error")
        registered = result.localisation == "registered"
        sent = self.pub_pose.put(pose_message(frame, result.pose, registered))
        obs = observations_message(frame, result)
        if obs is not None:
            self.pub_obs.put(obs)
        status.count(f"localisation.{result.localisation}")
        status.count(f"reason.{result.reason}")
        for issue in result.issues:
            kind, _, detail = issue.partition(":")
            status.count(f"issue.{kind}")
            if detail:
                status.refuse("input", issue)
        status.state = "degraded" if result.issues else "running"
        status.tick()
        return sent

    def _fallback(self, frame: Frame, reason: str) -> PoseEstimate:
        """Odometry pose (with the current correction, where finite) after a failure."""
        o = frame.odometry
        pose = self.core.correction @ Pose2(o.x, o.y, o.theta)
        if not pose.is_finite():
            pose = Pose2(o.x, o.y, o.theta)
        self.bus.status.count("localisation.odometry")
        self.bus.status.count(f"reason.{reason}")
        self.bus.status.state = "degraded"
        sent = self.pub_pose.put(pose_message(frame, pose, registered=False))
        self.bus.status.tick()
        return sent

    def step(self) -> None:
        """Apply pending settings updates, then handle the newest frame (if one came)."""
        applied = self.live.poll()
        if applied is not None:
            self.core.configure(applied)
        frame = self.frames.take()
        if frame is None:
            return
        skipped = self.frames.dropped - self.bus.status.get("frames_skipped")
        if skipped > 0:
            self.bus.status.count("frames_skipped", skipped)
        self.handle(frame)


def run(bus: Bus, settings: PerceptionSettings, stop: threading.Event) -> None:
    """The service's entry point: build the node, start the bus, serve until ``stop``."""
    start_node(bus, PerceptionNode(bus, settings), stop)
