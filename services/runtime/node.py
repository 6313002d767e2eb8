"""The node skeleton every service runs: its loop, its live settings, its start.

A service's node is a :class:`LiveNode` (settings changed only through live updates);
one that reacts to its inputs is a :class:`ReactiveNode` whose ``step`` handles what
arrived (:func:`serve` is its loop). :func:`start_node` is what an entry point does once
the node is built.
"""

from __future__ import annotations

import logging
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Collection
from typing import ClassVar, Generic, Protocol

from services.bus import Bus
from services.runtime.settings import LiveSettings, S


def serve(bus: Bus, step: Callable[[], None], stop: threading.Event, poll_s: float) -> None:
    """The loop of a node that reacts to its inputs.

    The loop of a node that reacts to its inputs: wait for the bus to wake it (or
    ``poll_s`` s), run ``step``, and count an exception of a step in the status
    (``errors``, ``last_error``) instead of going down; until ``stop`` is set.
    """
    while not stop.is_set():
        bus.wait(poll_s)
        if stop.is_set():
            break
        try:
            step()
        except Exception as exc:  # keep the service up; the error is counted
            bus.status.error("step", exc)


class Node(Protocol):
    """What a service's entry point serves (:func:`start_node`)."""

    def describe(self) -> str:
        """The start-up line of the log: what the node runs with."""
        ...

    def run(self, stop: threading.Event) -> None:
        """The service loop, until ``stop`` is set."""
        ...


class LiveNode(Generic[S]):
    """A node on ``bus`` whose settings change only through live updates (SettingsUpdate/1).

    ``live_keys``: the top-level settings that may change while running (all if None).
    """

    def __init__(self, bus: Bus, settings: S, live_keys: Collection[str] | None = None) -> None:
        self.bus = bus
        self.live = LiveSettings(bus, settings, live_keys)

    @property
    def settings(self) -> S:
        """The settings in force (the newest applied live update)."""
        return self.live.current


class ReactiveNode(LiveNode[S], ABC):
    """The skeleton of a node that reacts to its inputs: ``step`` handles what arrived.

    ``run`` is the loop :func:`serve` runs: ``step`` after every wake-up of the bus (or
    every ``POLL_S`` s), an exception of a step counted instead of taking the node down.
    """

    POLL_S: ClassVar[float] = 0.1
    """s: longest wait for the bus before the loop looks again (at ``stop``)."""

    @abstractmethod
    def step(self) -> None:
        """Handle everything that has arrived since the last step."""

    def run(self, stop: threading.Event) -> None:
        """The service loop (:func:`serve`) until ``stop`` is set."""
        serve(self.bus, self.step, stop, self.POLL_S)


def start_node(bus: Bus, node: Node, stop: threading.Event) -> None:
    """Start ``bus``, log the node's start-up line, serve ``node`` until ``stop`` is set.

    What a service's entry point does once its node is built; the line is logged as
    ``semnav.<service>``.
    """
    bus.start()
    logging.getLogger(f"semnav.{bus.service}").info("%s", node.describe())
    node.run(stop)
