"""Array types for annotations: NumPy arrays of float64, int64 and bool values, of any shape.

Shapes and units stay in the docstrings ((m, 3) newtons, ...); these say only what the entries are.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[np.float64]
IntArray: TypeAlias = npt.NDArray[np.int64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]
