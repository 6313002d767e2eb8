"""``python -m services.planner``: the global planner (CbfGrid, pose, goal in; Path out)."""

import sys

from services.planner.config import PlannerSettings
from services.planner.node import run
from services.runtime import service_main

if __name__ == "__main__":
    sys.exit(service_main("planner", PlannerSettings, run, __doc__ or ""))
