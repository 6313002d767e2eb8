"""Array type aliases shared by the services (numpy arrays of one dtype, any shape)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
"""float64 array; the shape is stated where it is used."""
Float32Array = NDArray[np.float32]
"""float32 array (images, grids as they travel on the wire)."""
IntArray = NDArray[np.int64]
"""int64 array (indices, labels)."""
BoolArray = NDArray[np.bool_]
"""Boolean mask."""
