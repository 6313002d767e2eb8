"""``python -m services.perception``: segmentation and localisation of the simulator's frames."""

import sys

from services.perception.config import PerceptionSettings
from services.perception.node import run
from services.runtime import service_main

if __name__ == "__main__":
    sys.exit(service_main("perception", PerceptionSettings, run, __doc__ or ""))
