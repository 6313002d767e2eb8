"""``python -m services.dashboard``: the viser dashboard of the whole loop."""

import sys

from services.dashboard.config import DashboardSettings
from services.dashboard.node import run
from services.runtime import service_main

if __name__ == "__main__":
    sys.exit(service_main("dashboard", DashboardSettings, run, __doc__ or ""))
