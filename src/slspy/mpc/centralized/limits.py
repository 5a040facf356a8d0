"""The size thresholds of the centralized solve, and how it reads a disturbance set's intervals.

Kept in one module that the others read at call time, so that a test can lower a threshold for every part.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Up to this many states the data's dependence on x(0) is read off once (n + 1 cvxpy evaluations at setup).
_AFFINE_STATES = 100
#: The robust problems' nominal subspaces (dense linear algebra, SVDs of size m (T-1)) are used up to this many
#: states and predicted inputs; above, the nominal column is solved as maps.
_SUBSPACE_STATES = 100
_SUBSPACE_INPUTS = 1000
#: Compiled problems (and subspace bases) kept for the zero patterns of x(0) met most recently.
_SUBSPACE_CACHE = 8



def _box_intervals(dist: Any, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(lb, ub)`` when the disturbance set is a set of intervals (:meth:`DisturbanceSet.intervals`), else None."""
    return None if dist is None else dist.intervals(n)
