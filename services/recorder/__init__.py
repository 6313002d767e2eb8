"""Record the wire into MCAP files, look inside them, and replay them into a stack.

* :class:`~services.recorder.node.Recorder` (``Recorder(bus, path, keys, viewer=True)``,
  ``start()`` / ``stop()``): one msgpack channel per key with the wire bytes as they came,
  plus Foxglove viewer channels derived from the same messages.
* :func:`~services.recorder.mcapio.info` / :func:`~services.recorder.mcapio.read_raw`:
  what a file holds, and its raw messages (a file cut short by a crash included).
* :class:`~services.recorder.node.Replayer`: publish the raw channels back, at a rate or
  in lockstep with the controller's answers.

``docs/recording.md`` is the user's guide.
"""

from services.recorder.config import RecorderSettings, ReplaySettings
from services.recorder.mcapio import info, read_raw
from services.recorder.node import Recorder, Replayer
from services.recorder.pacing import FRAME_KEY

__all__ = [
    "FRAME_KEY",
    "Recorder",
    "RecorderSettings",
    "ReplaySettings",
    "Replayer",
    "info",
    "read_raw",
]
