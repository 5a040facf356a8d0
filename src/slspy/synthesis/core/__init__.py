"""The synthesis core: what SLS and IOP share, below both.

============================  ==================================================================
:mod:`.variables`             FIR decision variables on their supports (one vector, sparse images)
:mod:`.modules`               objective and constraint module bases, with declared capabilities
:mod:`.quadratic`             the quadratic-objective protocol (sparse least squares, dense Gram)
:mod:`.equations`             linear equations: collecting, stacking, residuals
:mod:`.locality`              the locality supports and the one boolean matrix power (SLS, IOP, MPC)
:mod:`.achievability`         the one builder of achievability equations ``E v = e`` (SLS, IOP, MPC)
:mod:`.achievability_dense`   its dense per-column entry point (small local systems)
:mod:`.kkt`                   the direct equality-constrained QP solver (sparse KKT, dense fallback)
:mod:`.cvxpy_backend`         running cvxpy and mapping its statuses to slspy's errors
:mod:`.executors`             serial / process / Dask executors for independent subproblems
:mod:`.problem`               one solve's context (:class:`SynthesisProblem`)
:mod:`.paths`                 the solve-path contract and the generic paths (KKT, cvxpy)
:mod:`.algorithm`             :class:`ModularAlgorithm`: modules, path selection, the workflow
============================  ==================================================================
"""

from slspy.synthesis.core.algorithm import ModularAlgorithm
from slspy.synthesis.core.modules import ColumnObjective, Constraint, Custom, Objective, Scale, Weighted
from slspy.synthesis.core.paths import Cost, CvxpyPath, KKTPath, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.core.quadratic import GramForm, QuadraticForm, QuadraticObjective
from slspy.synthesis.core.variables import FIRMapVariable, FIRVariables

__all__ = [
    "ModularAlgorithm",
    "Objective",
    "Constraint",
    "Weighted",
    "Scale",
    "Custom",
    "ColumnObjective",
    "SolvePath",
    "Cost",
    "Solution",
    "PathDeclined",
    "CvxpyPath",
    "KKTPath",
    "SynthesisProblem",
    "QuadraticObjective",
    "QuadraticForm",
    "GramForm",
    "FIRVariables",
    "FIRMapVariable",
]
