"""The immutable outcome of a synthesis."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slspy.controllers.base import ControllerModel

__all__ = ["SynthesisResult"]


@dataclass(frozen=True)
class SynthesisResult:
    """What a solve produced.

    Attributes
    ----------
    status : str
        ``"optimal"`` (or ``"optimal_inaccurate"``, which also warned); failures raise instead.
    objective_value : float
        The optimal value of the composed objective (0.0 for a feasibility problem).
    controller : ControllerModel
        The time-domain controller realizing the maps.
    maps : dict of str to ndarray
        The closed-loop maps, ``(T+1, rows, cols)`` each (read-only); also
        available as attributes ``phi_x``, ``phi_u``, ``phi_xx``, ... .
    build_time, solve_time : float
        Seconds spent building the problem (slspy's own model construction) and
        solving it. On the cvxpy path ``solve_time`` is cvxpy's canonicalization
        plus the solver, reported apart in ``info["compile_time"]`` and
        ``info["solver_time"]``.
    solver : str
        The solver that ran (``"CLARABEL"``, ..., or ``"direct-kkt"``).
    info : dict
        Extra reported values (for example the achievability residual of an
        approximate design, or the number of column subproblems).
    """

    status: str
    objective_value: float
    controller: ControllerModel
    maps: dict[str, np.ndarray]
    build_time: float
    solve_time: float
    solver: str
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for value in self.maps.values():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False

    def __getattr__(self, name: str) -> Any:
        if name.startswith("phi_"):
            maps = self.__dict__.get("maps", {})
            key = name[4:]
            if key in maps:
                return maps[key]
        raise AttributeError(f"{type(self).__name__!r} has no attribute {name!r}")
