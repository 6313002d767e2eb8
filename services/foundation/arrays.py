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
Int32Array = NDArray[np.int32]
"""int32 array (instance images, index grids as they travel on the wire)."""
UInt8Array = NDArray[np.uint8]
"""uint8 array (RGB images)."""
BoolArray = NDArray[np.bool_]
"""Boolean mask."""
