"""``python -m services.mapper``: the object mapper (Observations in, ObjectLibrary out)."""

import sys

from services.mapper.config import MapperSettings
from services.mapper.node import run
from services.runtime import service_main

if __name__ == "__main__":
    sys.exit(service_main("mapper", MapperSettings, run, __doc__ or ""))
