"""The one interface of the dashboard's layers, and the small pieces they share.

A layer draws one concept (poses, objects, the CBF grid, the plan, the camera, status,
the controls) from the :class:`~services.dashboard.state.DashboardState`. It remembers
which stream versions it drew last, so it redraws only when its data changed, and it
respects its own maximum rate (monotonic time) so heavy layers stay decimated.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

import numpy as np
import viser
from numpy.typing import NDArray

from schemas.messages import Message
from services.dashboard.config import DashboardSettings
from services.dashboard.state import DashboardState

M = TypeVar("M", bound=Message)

Pushed = Callable[[str, int], None]
"""Told ``(layer name, seq of the message shown)`` once a layer's update went to viser."""


@dataclass(frozen=True)
class Clock:
    """The time of one render: ``now`` monotonic s (rates, health), ``wall`` time.time() s."""

    now: float
    wall: float


class Layer(Protocol):
    """One concept on the scene or the panels, redrawn when its streams change."""

    name: str
    """The layer's name (the key of :attr:`DashboardView.renders`)."""
    renders: int
    """How often the layer was rebuilt (for tests and the benchmark)."""

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Redraw what changed in ``state`` since the last update, if the rate allows."""
        ...


class Watch:
    """The summed version of some streams, and the sum a layer drew last."""

    def __init__(self, *streams: str) -> None:
        self.streams = streams
        self.drawn: int | None = None

    def version(self, state: DashboardState) -> int:
        """The streams' summed version now (0: none has arrived yet)."""
        return sum(state.versions.get(s, 0) for s in self.streams)

    def changed(self, state: DashboardState) -> bool:
        """True when some stream has arrived and changed since :meth:`mark`."""
        v = self.version(state)
        return v != 0 and v != self.drawn

    def mark(self, state: DashboardState) -> None:
        """Remember the current version as drawn."""
        self.drawn = self.version(state)


class Rate:
    """Allows an action at most ``rate`` times per second (monotonic time)."""

    def __init__(self, rate: float) -> None:
        self.period = 1.0 / rate
        self.last = -math.inf

    def due(self, now: float) -> bool:
        """True (and counted) when a period has passed since the last allowed action."""
        if now - self.last >= self.period:
            self.last = now
            return True
        return False


class Stream(Generic[M]):
    """One stream a layer draws: its newest message, once per change, at most at ``rate``."""

    def __init__(self, suffix: str, model: type[M], rate: float | None = None) -> None:
        self.suffix = suffix
        self.model = model
        self._watch = Watch(suffix)
        self._rate = None if rate is None else Rate(rate)

    def fresh(self, state: DashboardState, now: float) -> M | None:
        """The newest message if it changed since the last call and the rate allows, else None.

        Args:
            state: the dashboard's state model.
            now: monotonic time, s (for the rate).
        """
        if not self._watch.changed(state):
            return None
        if self._rate is not None and not self._rate.due(now):
            return None
        self._watch.mark(state)
        return state.get(self.suffix, self.model)


@dataclass(frozen=True)
class Canvas:
    """What the layers draw with: the viser scene, the settings and the push hook."""

    scene: viser.SceneApi
    settings: DashboardSettings
    pushed: Pushed


class StreamLayer(ABC, Generic[M]):
    """A layer that draws one stream: its newest message once per change, at most at its rate.

    A subclass names itself (``name``) and draws a message in :meth:`draw`; ``renders``
    counts the draws.
    """

    name: str

    def __init__(self, canvas: Canvas, stream: Stream[M]) -> None:
        self.renders = 0
        self.scene = canvas.scene
        self.settings = canvas.settings
        self._pushed = canvas.pushed
        self.stream = stream

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Draw the stream's newest message if it changed and the stream's rate allows."""
        msg = self.stream.fresh(state, clock.now)
        if msg is None:
            return
        self.renders += 1
        self.draw(msg)

    @abstractmethod
    def draw(self, msg: M) -> None:
        """Draw ``msg``, the stream's newest message."""

    def pushed(self, seq: int) -> None:
        """Tell the push hook that the scene update showing message ``seq`` went to viser."""
        self._pushed(self.name, seq)


class Text:
    """A markdown element that is only re-sent when its text changed."""

    def __init__(self, handle: Any) -> None:
        self.handle = handle
        self._content: str = handle.content

    @property
    def content(self) -> str:
        """The text shown."""
        return self._content

    @content.setter
    def content(self, text: str) -> None:
        if text != self._content:
            self._content = text
            self.handle.content = text


class SceneNode:
    """One scene node named ``name``: replaced on every draw, removed when empty."""

    def __init__(self, scene: viser.SceneApi, name: str) -> None:
        self.scene = scene
        self.name = name
        self.handle: Any | None = None
        """The scene node, None while nothing is drawn."""

    def remove(self) -> None:
        """Remove the node (if drawn)."""
        if self.handle is not None:
            self.handle.remove()
            self.handle = None


class Segments(SceneNode):
    """A line-segment scene node; segments are float32 (N, 2, 3), world frame, m."""

    def __init__(
        self, scene: viser.SceneApi, name: str, color: tuple[int, int, int], thickness: float
    ) -> None:
        super().__init__(scene, name)
        self.color = color
        self.thickness = thickness

    def draw(self, seg: NDArray[np.float32]) -> None:
        """Show ``seg`` (float32 (N, 2, 3)); none removes the node."""
        if seg.shape[0] == 0:
            self.remove()
            return
        self.handle = self.scene.add_line_segments(
            self.name, seg, self.color, thickness=self.thickness
        )


class Points(SceneNode):
    """A point-cloud scene node; points are float32 (N, 3), world frame, m; colours uint8 (N, 3)."""

    def __init__(self, scene: viser.SceneApi, name: str, size: float) -> None:
        super().__init__(scene, name)
        self.size = size

    def draw(self, pts: NDArray[np.float32], cols: NDArray[np.uint8]) -> None:
        """Show ``pts`` with colours ``cols``; none removes the node."""
        if pts.shape[0] == 0:
            self.remove()
            return
        self.handle = self.scene.add_point_cloud(
            self.name,
            pts,
            cols,
            point_size=self.size,
            point_shape="circle",
            point_shading="flat",
        )


def remove_all(handles: list[Any]) -> None:
    """Remove every scene node in ``handles`` and empty the list."""
    for h in handles:
        h.remove()
    handles.clear()
