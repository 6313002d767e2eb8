"""Record the wire into MCAP files, look inside them, and replay them into a stack.

* :class:`~services.recorder.node.Recorder` (``Recorder(bus, path, keys, viewer=True)``,
  ``start()`` / ``stop()``): one msgpack channel per key with the wire bytes as they came,
  plus Foxglove viewer channels derived from the same messages.
* :func:`~services.recorder.reader.info` / :func:`~services.recorder.reader.read_raw`:
  what a file holds, and its raw messages (a file cut short by a crash included).
* :class:`~services.recorder.replayer.Replayer`: publish the raw channels back, at a rate or
  in lockstep with the controller's answers.

``docs/recording.md`` is the user's guide.
"""

from services.recorder.config import RecorderSettings, ReplaySettings
from services.recorder.node import Recorder
from services.recorder.pacing import FRAME_KEY
from services.recorder.reader import info, read_raw
from services.recorder.replayer import Replayer

__all__ = [
    "FRAME_KEY",
    "Recorder",
    "RecorderSettings",
    "ReplaySettings",
    "Replayer",
    "info",
    "read_raw",
]
