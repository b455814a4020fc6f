"""How predicted actions are scored against the expert's, once for every command that scores them.

No torch here: the policy node's tools (enavi-replay) score ONNX models without loading it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["mae"]


def mae(predicted: npt.NDArray[Any], expert: npt.NDArray[Any]) -> tuple[float, float, int]:
    """``(linear MAE, angular MAE, frames scored)`` over the frames whose expert action is finite."""
    known = np.isfinite(expert).all(axis=1)
    if not known.any():
        return math.nan, math.nan, 0
    error = np.abs(np.asarray(predicted, np.float64)[known] - np.asarray(expert, np.float64)[known])
    return float(error[:, 0].mean()), float(error[:, 1].mean()), int(known.sum())
