"""A program for tests/supervisor/test_forked.py, run as ``python -m`` or forked.

``python -m tests.supervisor.forked_child OUT CODE``: writes what it sees of itself to
OUT (JSON), registers an atexit handler that writes OUT.atexit, then exits with CODE; a
CODE of ``wait`` blocks until a signal ends it.
"""

import atexit
import json
import os
import signal
import sys
from pathlib import Path

if __name__ == "__main__":
    out = Path(sys.argv[1])
    atexit.register(lambda: out.with_suffix(".atexit").write_text("ran"))
    seen = {
        "argv": sys.argv[1:],
        "name": __name__,
        "pid": os.getpid(),
        "pgid": os.getpgid(0),
        "sid": os.getsid(0),
        "marker": os.environ.get("FORKED_CHILD_MARKER"),
    }
    out.write_text(json.dumps(seen))
    if sys.argv[2] == "wait":
        signal.pause()
    sys.exit(int(sys.argv[2]))
