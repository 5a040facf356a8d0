"""The factory of the DLMPC solvers: the nominal or the robust solver for a problem."""

from __future__ import annotations

from typing import Any

from slspy.mpc.dlmpc.nominal import DLMPCSolver
from slspy.mpc.dlmpc.registry import solver_class
from slspy.mpc.dlmpc.robust import RobustDLMPCSolver  # noqa: F401  (imported: registers the robust solver)

__all__ = ["make_dlmpc_solver"]


def make_dlmpc_solver(A: Any, B2: Any, Q_sqrt: Any, R_sqrt: Any, *, horizon: int, locality: int, state_K: Any,
                      state_lower: Any, state_upper: Any, input_K: Any, input_lower: Any, input_upper: Any,
                      disturbance: Any = None, rho: float = 1.0, adaptive_rho: bool = True, tolerance: float = 1e-5,
                      max_iterations: int = 5000, executor: Any = "serial", chunk_size: int = 2048,
                      relaxation: float = 1.6) -> DLMPCSolver:
    """The DLMPC solver of a problem: :class:`DLMPCSolver` without disturbance, :class:`RobustDLMPCSolver` with one.

    The parameters are those of :class:`DLMPCSolver`; ``disturbance`` is ``None``, a
    :class:`~slspy.mpc.constraints.DisturbanceSet` (polytopic or locally bounded) or the tagged tuples
    ``("polytopic", G, lower, upper)`` / ``("locally_bounded", sigma)``. The solver classes register
    themselves by kind (:mod:`slspy.mpc.dlmpc.registry`), so a registered subclass is picked up here.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.mpc import LocallyBoundedDisturbance
    >>> from slspy.mpc.dlmpc import make_dlmpc_solver
    >>> from slspy.mpc.plants import pendulum_chain
    >>> plant = pendulum_chain(3)
    >>> n, m = plant.B2.shape
    >>> solver = make_dlmpc_solver(plant.A, plant.B2, np.eye(n), np.eye(m), horizon=4, locality=3,
    ...                            state_K=np.eye(n), state_lower=-np.ones(n), state_upper=np.ones(n),
    ...                            input_K=None, input_lower=None, input_upper=None,
    ...                            disturbance=LocallyBoundedDisturbance(sigma=0.01))
    >>> type(solver).__name__
    'RobustDLMPCSolver'
    """
    cls = solver_class(disturbance)
    options = dict(horizon=horizon, locality=locality, state_K=state_K, state_lower=state_lower,
                   state_upper=state_upper, input_K=input_K, input_lower=input_lower, input_upper=input_upper,
                   rho=rho, adaptive_rho=adaptive_rho, tolerance=tolerance, max_iterations=max_iterations,
                   executor=executor, chunk_size=chunk_size, relaxation=relaxation)
    if disturbance is not None:
        options["disturbance"] = disturbance
    return cls(A, B2, Q_sqrt, R_sqrt, **options)


