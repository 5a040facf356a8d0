"""Centralized SLS-MPC: one cvxpy problem per controller, compiled once, re-solved with Clarabel each step (private).

The measured state ``x(0)`` is a cvxpy ``Parameter`` and the problem is DPP,
so a re-solve only re-applies the parameter to the cached problem data
and calls the solver. The robust problems keep one compiled problem per
nominal subspace (which depends on the zero entries of ``x(0)``; see
:class:`CentralizedProblem`). docs/mpc.md, "How the centralized solve works".

Modules, bottom to top: ``limits`` (size thresholds), ``blocks`` (masked blocks, patterns, the result),
``achievability`` (:func:`~slspy.mpc.centralized.achievability._achievability`, the engine's one construction of
the achievability equations, on the kernel ``slspy.synthesis.core.achievability``), ``tightening`` (the
tightenings the disturbance sets call back),
``formulation`` (one compiled problem), ``subspaces`` (the robust problems' nominal subspaces), ``problem``
(:class:`CentralizedProblem`, :func:`memory_estimate`) and ``diagnosis`` (:func:`infeasible_rows`).
"""

from slspy.mpc.centralized.blocks import Solution
from slspy.mpc.centralized.diagnosis import infeasible_rows
from slspy.mpc.centralized.limits import _box_intervals
from slspy.mpc.centralized.problem import CentralizedProblem, memory_estimate
from slspy.mpc.centralized.subspaces import _NominalSubspaces
from slspy.mpc.constraints import signed_rows

__all__ = ["CentralizedProblem", "Solution", "signed_rows", "memory_estimate", "infeasible_rows",
           "_box_intervals", "_NominalSubspaces"]
