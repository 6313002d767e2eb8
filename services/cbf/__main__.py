"""``python -m services.cbf``: the object-aware CBF service (ObjectLibrary in, CbfGrid out)."""

import sys

from services.cbf.config import CbfSettings
from services.cbf.node import run
from services.runtime import service_main

if __name__ == "__main__":
    sys.exit(service_main("cbf", CbfSettings, run, __doc__ or ""))
