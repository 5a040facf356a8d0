"""Distributed and localized SLS-MPC (DLMPC) by ADMM.

Amo Alonso & Matni, "Distributed and localized closed-loop model predictive
control via system level synthesis" (CDC 2020; IEEE TCNS 2022). At each step
the localized SLS-MPC problem

    minimize    sum_{k=0}^{T-1} ||Q_sqrt x(k)||^2 + sum_{k=0}^{T-2} ||R_sqrt u(k)||^2
    subject to  x(k) = Phi_x[k+1] x0,  u(k) = Phi_u[k+1] x0,
                Phi_x[1] = I,  Phi_x[k+1] = A Phi_x[k] + B2 Phi_u[k]    (k = 1..T-1),
                supp Phi_x[k] in M,  supp Phi_u[k] in M_u                (locality),
                lower_x <= K_x x(k) <= upper_x  (k = 1..T-1),
                lower_u <= K_u u(k) <= upper_u  (k = 0..T-2),

with ``M = (I | (A != 0))^(d-1)`` (boolean power; equal to ``(A != 0)^(d-1)``
whenever ``A`` has a nonzero diagonal, as in every toolbox example) and
``M_u = (|B2|' M != 0)``, is solved by consensus ADMM between

* **row agents** (the cost and constraint rows). Every row of ``Q_sqrt``,
  ``R_sqrt``, ``K_x`` and ``K_u`` touches a few states (or inputs) of one time
  step; the terms with the same support form one agent (a term whose support
  lies inside a larger agent's is absorbed into it, up to three constraint
  rows per agent), which holds its own copy of the rows of ``Phi`` it touches.
  Its update, ``argmin f_a(Phi_a x0) + rho/2 ||Phi_a - Psi_a + Lambda_a||^2``,
  moves every row ``i`` only along ``x0`` restricted to the row's locality,
  ``phi_i = v_i + alpha_i x0|L_i``, so it is a QP in ``|support|`` scalars:
  a clip in closed form for single-row agents ("explicit DLMPC", box
  constraints) and an exact active-set enumeration (at most ``3^3`` systems,
  batched) for coupled rows;
* **column agents** (the achievability equations of one column of
  ``Phi``, on its locality footprint): the update is the weighted projection
  of the copies' average onto the affine set, precomputed once per column as a
  null-space basis; columns with identical local data share one basis and are
  projected by one matrix product.

Every subproblem has the size of a locality footprint (independent of the
network size); both phases are batched numpy operations over groups of equal
size and run on slspy's executors by chunks (serial, processes, Dask) with
bit-identical results.

Robust DLMPC (a polytopic or locally bounded disturbance) is
:class:`RobustDLMPCSolver`, built on the same agents, column projections and
ADMM loop. :func:`make_dlmpc_solver` picks the solver for a problem (the path
table and :class:`~slspy.mpc.SLSMPC` use it); ``DLMPCSolver(...,
disturbance=...)`` forwards to it.

The package, bottom to top (each module imports only those above it):

* ``options`` -- :class:`DLMPCStep` and the validation of the options;
* ``registry`` -- the solver classes by kind (they register themselves);
* ``agents`` -- the row agents and their prox (the row phase);
* ``columns`` -- the achievability equations of a column (:func:`column_system`,
  DLMPC's one construction of them) and the column projections;
* ``admm`` -- the iteration, the stopping rule and the penalty updates;
* ``nominal`` -- :class:`DLMPCSolver`;
* ``robust_rows``, ``polytope``, ``robust_layout``, ``startup`` -- the robust
  row subproblems, the general polytope, the row-chunk layout and the cold start;
* ``robust`` -- :class:`RobustDLMPCSolver`;
* ``factory`` -- :func:`make_dlmpc_solver` and the engine of :class:`~slspy.mpc.SLSMPC`.
"""


from slspy.mpc.dlmpc.factory import make_dlmpc_solver
from slspy.mpc.dlmpc.nominal import DLMPCSolver
from slspy.mpc.dlmpc.options import DLMPCStep, check_options
from slspy.mpc.dlmpc.robust import RobustDLMPCSolver

__all__ = ["DLMPCSolver", "RobustDLMPCSolver", "DLMPCStep", "make_dlmpc_solver", "check_options"]
