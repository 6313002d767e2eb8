"""``python -m services.ping``: a bus echo responder for round-trip measurements.

Every Goal on ``<ns>/diag/ping/goal`` is re-published on ``<ns>/diag/pong/goal`` and every
Frame on ``<ns>/diag/ping/frame`` on ``<ns>/diag/pong/frame``, decoded and re-encoded on
the way (so a round trip includes the codec, as any service's would). The reply keeps the
request's ``seq`` in its ``frame_seq``. Used by tests and ``benchmarks/bench_bus.py``.
"""

from __future__ import annotations

import sys
import threading

from pydantic import BaseModel

from schemas.keys import Topic
from schemas.messages import Frame, Goal, Message
from services.bus import Bus, Publisher, Queue
from services.runtime import service_main


class PingSettings(BaseModel):
    """No settings: the responder only echoes."""


def run(bus: Bus, settings: PingSettings, stop: threading.Event) -> None:
    """Echo every ping as a pong until ``stop`` is set."""
    pairs: list[tuple[Queue[Message], Publisher[Message]]] = []
    for name, model in (("goal", Goal), ("frame", Frame)):
        box: Queue[Message] = bus.queue(Topic(f"diag/ping/{name}", model), maxlen=1024)
        pairs.append((box, bus.publisher(Topic(f"diag/pong/{name}", model))))
    bus.start()
    while not stop.is_set():
        bus.wait(0.1)
        for box, pub in pairs:
            for msg in box.drain():
                pub.put(msg.model_copy(update={"frame_seq": msg.seq}))
                bus.status.tick()


if __name__ == "__main__":
    sys.exit(service_main("ping", PingSettings, run, __doc__ or ""))
