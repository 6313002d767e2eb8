"""``python -m services.controller``: the MPC-CBF controller service.

Pose, CBF grid, goal and path in; a VelocityCommand per pose and the MPC's Plan out (see
services/controller/node.py).
"""

import sys

from services.controller.config import ControllerSettings
from services.controller.node import run
from services.runtime import service_main

if __name__ == "__main__":
    sys.exit(service_main("controller", ControllerSettings, run, __doc__ or ""))
