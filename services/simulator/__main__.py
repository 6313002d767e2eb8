"""``python -m services.simulator``: the PyBullet simulator service."""

import sys

from services.runtime import service_main
from services.simulator.config import SimulatorSettings
from services.simulator.node import run

if __name__ == "__main__":
    sys.exit(service_main("simulator", SimulatorSettings, run, __doc__ or ""))
