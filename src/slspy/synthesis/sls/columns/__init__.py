"""Column-wise (separable, localized) SLS for state feedback: the column solve paths' machinery.

With a column-separable objective and constraints, the state-feedback
synthesis splits into one small problem per column ``j`` of ``Phi``
(Wang, Matni, Doyle, *Separable and localized system level synthesis*,
arXiv:1701.05880):

.. math::

    \\min \\sum_{\\tau=1}^{T} s_j \\|C_1 x_\\tau + D_{12} u_\\tau\\|^2
    \\quad\\text{s.t.}\\quad x_1 = e_j,\\ x_{\\tau+1} = A x_\\tau + B_2 u_\\tau,\\ x_{T+1} = 0,

with ``x_tau = Phi_x[tau][:, j]``, ``u_tau = Phi_u[tau][:, j]`` restricted to
their supports and ``s_j = (B_1 B_1')_{jj}`` (separability needs ``B_1 B_1'``
diagonal). Only the states ``F_j`` and actuators ``U_j`` of column ``j``'s
footprint are variables, and only the equation rows ``R_j`` they touch are
kept, so each subproblem's size is independent of the network's size.

How the work is organized (everything vectorized over columns):

1. the per-``tau`` supports come from the constraints' ``sparse_support``
   (:class:`~slspy.sls.Locality` uses
   :func:`~slspy.synthesis.core.locality.locality_patterns`, the one
   implementation of the locality convention) and are packed into one sparse
   matrix on their union whose entries carry bit sets of the ``tau`` at which
   they are free (:mod:`.tausets`, any horizon);
2. columns are grouped by footprint shape ``(|F|, |U|, |R|)``; the local data
   (``A[R, F]``, ``B2[R, U]``, the embedding of ``F`` in ``R``, the bit masks,
   the local Gram matrix of the weights) are gathered for a whole group at
   once and hashed: columns with identical local data share one KKT
   factorization, and columns whose row ``j`` also sits at the same position
   share the solution;
3. each distinct local KKT system is ordered by time, which makes it banded
   (bandwidth ``|F| + |U| + |R|``), and factorized with LAPACK's banded LU
   (``O(T k^3)`` instead of ``O((T k)^3)``; a chunk's problems are
   assembled, refined and checked together, only the LU and its solves run
   one problem at a time); badly scaled local data (an
   input matrix of ``1e-8``) are balanced first (row and column
   equilibration, powers of two) and the objective normalized, so that tiny
   regularizations, which keep the system non-singular when locality makes
   equations redundant, stay small against every term; iterative refinement
   on the unregularized system removes their bias, and every solution's
   equations and optimality conditions are checked row by row against their
   own terms (a miss is re-solved by a rank-revealing method, which alone
   may find the equations inconsistent and raise
   :class:`~slspy.InfeasibleError`);
4. the distinct problems are split into chunks and run by an
   :mod:`~slspy.synthesis.core.executors` executor (with
   ``executor="processes"`` and a large network, step 2's gathering is also
   split by column blocks among forked workers; results are bit-identical);
5. each tap of the maps is gathered straight from the distinct solutions
   (int32 indices when they fit, no dense per-column blocks kept; the taps
   of one support share their read-only index arrays).

Without locality or support constraints every footprint is the whole
network, so all columns share one KKT matrix (up to the factor ``s_j``) and
differ only in the right-hand side ``x_1 = e_j``:
:func:`solve_shared_columns` solves them all with one backward Riccati
recursion of the terminal-constrained LQR and one forward pass with every
right-hand side at once (``O(T (n+m)^3)``), checking the KKT residuals.

Element-wise l1 terms (:class:`~slspy.ElementwiseL1` on ``Phi_x``/``Phi_u``,
weighted, alone or added to H2) are sums over entries, hence also separable:
each column then adds ``sum_tau W[tau, :, j]' |(x_tau, u_tau)|`` to its cost
and its subproblem is a small conic problem. Steps 1, 2, 4 and 5 are the
same (the local weights join the deduplication key); step 3 is replaced by
:func:`solve_conic_chunk`, one parametrized cvxpy problem per local structure
(right-hand side and weights as parameters, so canonicalization is paid once
per structure) solved with the user's solver (Clarabel by default) and
options, whose statuses are checked as on the centralized cvxpy path.
:class:`~slspy.ActuatorNorm` (rows of ``Phi_u`` across columns),
:class:`~slspy.L1` and :class:`~slspy.HInf` couple the columns and are not
decomposed.

The result's maps are :class:`~slspy.fir.SparseFIRMap` (one
``scipy.sparse`` matrix per ``tau``) when the network is large; see
:data:`DENSE_MAPS_MAX_STATES`.

The package, one concern a module:

========================  ===========================================================
:mod:`.options`           the tunables (:class:`ColumnOptions`)
:mod:`.plan`              is the problem column-separable, and with which weights
:mod:`.tausets`           per-entry sets of free ``tau`` (support patterns, any horizon)
:mod:`.lookup`            vectorized sparse indexing (entries of columns, positions, dedup)
:mod:`.gather`            the local data of every column, reduced to distinct problems
:mod:`.local_kkt`         the banded local KKT solves (quadratic objectives)
:mod:`.local_conic`       the small local conic problems (element-wise l1 terms)
:mod:`.riccati`           no locality: one Riccati recursion for all columns
:mod:`.assemble`          the maps, tap by tap, from the distinct solutions
:mod:`.solve`             the orchestration
========================  ===========================================================

Per-solve data travel in arguments and return values; nothing is kept at
module level, so concurrent solves in threads are independent. The tunables
travel in a :class:`~slspy.synthesis.sls.columns.options.ColumnOptions`
(frozen) passed to :func:`solve_columns`; the package attributes
``DENSE_MAPS_MAX_STATES`` etc. are its defaults (constants of
:mod:`.options`, read by no module of the package).
"""

from __future__ import annotations

from slspy.synthesis.sls.columns.local_conic import solve_conic_chunk
from slspy.synthesis.sls.columns.local_kkt import LOCAL_RESIDUAL_RETRY, solve_local_chunk
from slspy.synthesis.sls.columns.options import (
    DENSE_MAPS_MAX_STATES,
    PARALLEL_GATHER_MIN_COLUMNS,
    ColumnOptions,
)
from slspy.synthesis.sls.columns.plan import ColumnPlan, plan_columns, require
from slspy.synthesis.sls.columns.riccati import solve_shared_columns
from slspy.synthesis.sls.columns.solve import solve_columns

__all__ = [
    "ColumnOptions",
    "ColumnPlan",
    "plan_columns",
    "require",
    "solve_columns",
    "solve_shared_columns",
    "solve_local_chunk",
    "solve_conic_chunk",
    "DENSE_MAPS_MAX_STATES",
    "PARALLEL_GATHER_MIN_COLUMNS",
    "LOCAL_RESIDUAL_RETRY",
]
