"""Stop an episode's stack when the process running the episode dies.

``python -m services.runner.evaluation.watchdog PARENT PGID`` (a lost Dask worker is
SIGKILLed, so it cannot stop the supervisor it started; the supervisor's services then
stop themselves).

Polls every 0.5 s; exits when the stack's process group is gone; on the parent's death
sends SIGTERM to the group, SIGKILL 20 s later if it is still there.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Callable


def _exists(kill: Callable[[int, int], None], ident: int) -> bool:
    """Whether signal 0 through ``kill`` (os.kill, os.killpg) finds ``ident``."""
    try:
        kill(ident, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def main(argv: list[str]) -> int:
    """``PARENT PGID``: SIGTERM process group PGID once PARENT is gone; the exit code."""
    parent, pgid = int(argv[0]), int(argv[1])
    while _exists(os.killpg, pgid):
        if not _exists(os.kill, parent):
            try:
                os.killpg(pgid, signal.SIGTERM)
                deadline = time.monotonic() + 20.0
                while _exists(os.killpg, pgid) and time.monotonic() < deadline:
                    time.sleep(0.2)
                if _exists(os.killpg, pgid):
                    os.killpg(pgid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            return 0
        time.sleep(0.5)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
