r"""Norm objectives for SLS: H-infinity, l1 (l-infinity induced), element-wise l1, actuator group norms.

Every objective here is convex in the decision vector ``v`` and supports both
state and output feedback. The closed-loop map from ``w`` to ``z`` is
:func:`~slspy.synthesis.sls.objectives.closed_loop_map`,
:math:`G = \sum_{\tau=0}^{T} G[\tau] z^{-\tau}`.
"""

from __future__ import annotations

import numbers
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_real_array
from slspy.exceptions import DimensionError, InvalidValueError
from slspy.fir import fir_l1_norm
from slspy.synthesis.core.modules import ColumnObjective
from slspy.synthesis.sls.maps import SLSVariables
from slspy.synthesis.sls.modules import SLSObjective
from slspy.synthesis.sls.objectives import check_weights, closed_loop_map

if TYPE_CHECKING:  # cvxpy is imported on first use
    import cvxpy as cp

__all__ = [
    "HInf",
    "L1",
    "ElementwiseL1",
    "ActuatorNorm",
    "fir_hinf_epigraph",
    "fir_l1_norm",
]


def _weights(C1: Any, D12: Any, B1: Any, D21: Any, D11: Any, owner: str = "the objective") -> dict[str, Any]:
    return check_weights(owner, C1=C1, D12=D12, B1=B1, D21=D21, D11=D11)


def _fir_values(phi: SLSVariables, M: sp.csr_array, c: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The solved FIR map ``(T+1, rows, cols)`` of ``vec(G) = M v + c``."""
    v = np.zeros(phi.n_variables)
    for fmap in phi.maps.values():
        v[fmap.offset : fmap.offset + fmap.size] = phi.value(fmap.name)[fmap.mask]
    return (M @ v + c).reshape(phi.horizon + 1, *shape)


def fir_hinf_epigraph(
    phi: SLSVariables, M: sp.csr_array, c: np.ndarray, shape: tuple[int, int]
) -> tuple[cp.Variable, list[cp.Constraint]]:
    r"""``gamma`` and LMI constraints with ``||G||_inf <= gamma`` exactly (the bounded-real lemma).

    ``vec(G) = M v + c`` (C order over ``(tau, row, col)``, ``T+1`` taps, each
    ``rows x cols``, as returned by
    :func:`~slspy.synthesis.sls.objectives.closed_loop_map`).

    See Also
    --------
    HInf : the objective built on it.
    slspy.fir.fir_hinf_norm : the same norm of a fixed map.

    Notes
    -----
    Let ``s = min(rows, cols)`` and, if ``cols > rows``, work with the
    transpose :math:`G^\top` (same H-infinity norm), so that ``H[tau]`` is
    ``r x s`` with ``r = max(rows, cols)``. The FIR has the controllable
    shift-register realization with state
    :math:`\xi_k = (w_{k-1}, \dots, w_{k-T})` of size ``N = T s``:
    :math:`A_s` the block shift, :math:`B_s = [I; 0; \dots]`,
    :math:`C_s = [H_1 \cdots H_T]`, :math:`D_s = H_0`. By the discrete
    bounded-real lemma (non-strict form, exact because the realization is
    controllable and :math:`A_s` is nilpotent),
    :math:`\|G\|_\infty \le \gamma` iff some symmetric ``P`` satisfies

    .. math::

        \begin{bmatrix} A_s^\top P A_s - P & A_s^\top P B_s & C_s^\top \\
        B_s^\top P A_s & B_s^\top P B_s - \gamma I & D_s^\top \\
        C_s & D_s & -\gamma I \end{bmatrix} \preceq 0 .

    (Divide the Schur complement by ``gamma`` and set ``Q = gamma P`` to get
    the textbook form with ``gamma^2``; so minimizing ``gamma`` gives the
    norm itself, not its square.) ``P >= 0`` is implied: the (1,1) block gives
    :math:`P \succeq A_s^\top P A_s \succeq \dots \succeq (A_s^\top)^T P A_s^T = 0`,
    so it is not imposed. In the stacked coordinates
    :math:`(w_k, w_{k-1}, \dots, w_{k-T})` the first two block rows read
    :math:`E_1^\top P E_1 - E_2^\top P E_2 - \gamma\, e_0 e_0^\top` with
    :math:`E_1, E_2` the selections of blocks ``0..T-1`` and ``1..T``, and the
    coupling block is :math:`[H_0\ H_1 \cdots H_T]`: this is the matrix built here.

    Cost: one LMI of size ``(T+1) s + r`` with ``T s (T s + 1) / 2 + 1`` new
    scalar variables; for the 10-node chain (``s = 10``, ``r = 20``) and
    ``T = 20`` that is a 230 x 230 LMI with 20 101 variables. Interior-point
    solvers (Clarabel) form a dense Schur complement of size about
    ``((T+1)s + r)^2 / 2`` squared and are practical up to LMIs of roughly
    100 x 100; beyond that pass ``solver="SCS"`` (a first-order method whose
    iteration costs one eigendecomposition of the LMI) with tight tolerances.
    Measured on 2 cores (10-node chain, state feedback): ``T = 4`` (60 x 60)
    2.7 s and ``T = 8`` (110 x 110) 51 s with Clarabel; ``T = 20``
    (230 x 230) 32 s with SCS (``eps_abs = eps_rel = 1e-8``), the optimal
    value matching the grid norm of the designed map to 3e-9 relative.

    In output feedback the achievability equalities are rank deficient and
    Clarabel's default static regularization can fail on the LMI's KKT system
    (``NumericalError``): pass
    ``solver_options={"static_regularization_constant": 1e-7}`` or use SCS.

    Examples
    --------
    Minimizing ``gamma`` over the LMI of a fixed map gives its H-infinity norm:

    >>> import cvxpy as cp
    >>> import numpy as np, scipy.sparse as sp, slspy
    >>> from slspy.fir import fir_hinf_norm
    >>> from slspy.sls import SLSVariables, fir_hinf_epigraph
    >>> full = np.ones((3, 2, 2), dtype=bool)
    >>> phi = SLSVariables(slspy.systems.chain(2), 2, {"x": full, "u": full})
    >>> G = np.array([[[1.0, 0.0]], [[0.5, -0.5]], [[0.0, 0.25]]])  # a fixed map: vec(G) = 0 v + c
    >>> gamma, constraints = fir_hinf_epigraph(phi, sp.csr_array((G.size, phi.n_variables)), G.ravel(), (1, 2))
    >>> _ = cp.Problem(cp.Minimize(gamma), constraints).solve()
    >>> bool(np.isclose(gamma.value, fir_hinf_norm(G), rtol=1e-5))
    True
    """
    import cvxpy as cp

    taps = phi.horizon + 1
    rows, cols = shape
    idx = np.arange(taps * rows * cols).reshape(taps, rows, cols)
    r, s = rows, cols
    if cols > rows:
        idx = idx.transpose(0, 2, 1)
        r, s = cols, rows
    # H_stack[i, tau * s + j] = H[tau][i, j]  ->  C-order index (i, tau, j).
    order = idx.transpose(1, 0, 2).ravel()
    g = phi.expression(sp.csr_array(M[order]), np.asarray(c)[order])
    H = cp.reshape(g, (r, taps * s), order="C")
    N = (taps - 1) * s
    K = taps * s
    gamma = cp.Variable(name="hinf_gamma")
    P = cp.Variable((N, N), symmetric=True, name="hinf_P")
    zNs, zsN, zss = np.zeros((N, s)), np.zeros((s, N)), np.zeros((s, s))
    lead = cp.bmat([[P, zNs], [zsN, zss]])  # E1' P E1
    lag = cp.bmat([[zss, zsN], [zNs, P]])  # E2' P E2
    e0 = sp.csr_array((np.ones(s), (np.arange(s), np.arange(s))), shape=(K, K))
    lmi = cp.bmat([[lead - lag - gamma * e0, H.T], [H, -gamma * sp.identity(r, format="csr")]])
    return gamma, [lmi << 0]


class HInf(SLSObjective):
    r"""The H-infinity norm (not squared) of the closed-loop map from ``w`` to ``z``.

    .. math:: g(\Phi, h) = \|G\|_{\mathcal H_\infty} + h
              = \max_{\omega} \sigma_{\max}\Big(\sum_{\tau=0}^{T} G[\tau] e^{-j\omega\tau}\Big) + h

    computed exactly (not through the largest singular value of the stacked
    coefficients, which understates it) by the bounded-real lemma on the FIR's
    shift-register realization; see :func:`fir_hinf_epigraph` for the LMI and
    its cost. ``G`` is from
    :func:`~slspy.synthesis.sls.objectives.closed_loop_map`; pass
    ``C1, D12, B1, D21, D11`` to weight differently than the system's
    matrices. State and output feedback.

    After the solve, ``result.info["hinf_norm"]`` is the norm of the designed
    map on a dense frequency grid (:func:`slspy.analysis.fir_hinf_norm`).

    On a system without disturbances ``w`` or without performance outputs
    ``z`` (``B1`` with 0 columns or ``C1`` with 0 rows, and no weights that
    give them) the map is empty and its norm is 0 for every design, as
    :func:`~slspy.fir.fir_hinf_norm` says: :class:`~slspy.sls.SLS` warns
    :class:`~slspy.DegenerateProblemWarning`, the specialized paths decline
    and the ``"cvxpy"`` path returns an achievable design with objective 0.

    Solve paths: ``"cvxpy"`` (the exact LMI above) and, when this is the only
    objective (found through :meth:`sampled_map`), the certified paths
    ``"hinf-modal"`` and ``"hinf-dual-barrier"``
    (:mod:`slspy.synthesis.sls.hinf`, what ``method="auto"`` picks when
    they accept), ``"scs-hinf-certified"`` and ``"cvxpy-hinf-cuts"``
    (:class:`~slspy.synthesis.sls.hinf.cutting.HInfCuttingPlanePath`).

    See Also
    --------
    slspy.sls.H2 : the energy of the closed loop.
    L1 : the peak-to-peak gain.
    slspy.analysis.hinf_norm : the norm of a state-space system.

    Examples
    --------
    The optimum is the H-infinity norm of the designed FIR map, here checked on a dense frequency grid:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4)
    >>> from slspy.sls import HInf
    >>> result = (SLS(horizon=6) + HInf()).solve(plant)
    >>> G = np.concatenate([result.maps["x"], result.maps["u"]], axis=1)  # C1 Phi_x + D12 Phi_u, B1 = I
    >>> grid = np.linspace(0, np.pi, 2001)
    >>> peak = max(np.linalg.norm(np.tensordot(np.exp(-1j * w * np.arange(7)), G, axes=1), 2) for w in grid)
    >>> bool(np.isclose(result.objective_value, peak, rtol=1e-6))
    True
    """

    parametrization = "sls"

    column_coupling = "HInf (an H-infinity norm of the whole closed-loop map, an LMI) couples the columns"

    def __init__(self, *, C1: Any = None, D12: Any = None, B1: Any = None, D21: Any = None, D11: Any = None):
        self.weights = _weights(C1, D12, B1, D21, D11, type(self).__name__)

    def sampled_map(self, phi: SLSVariables) -> tuple[sp.csr_array, np.ndarray, tuple[int, int]]:
        """``(M, c, (rows, cols))`` with ``vec(G) = M v + c``: the map whose norm :meth:`compose` bounds.

        Declaring it is the capability the frequency-sampled cutting-plane
        path (:class:`~slspy.synthesis.sls.hinf.cutting.HInfCuttingPlanePath`)
        looks for; a subclass that overrides :meth:`compose` must declare it
        again to keep that path.
        """
        return closed_loop_map(phi, **self.weights)

    def compose(self, phi: SLSVariables, h: Any) -> Any:
        import cvxpy as cp

        M, c, shape = closed_loop_map(phi, **self.weights)
        if 0 in shape:  # no z or no w: the norm of an empty map is 0 (SLS.check_system warned)
            return cp.Constant(0.0) + h
        gamma, cons = fir_hinf_epigraph(phi, M, c, shape)
        phi.add_constraints(cons)
        return gamma + h

    #: LMIs larger than this go to SCS (first-order) unless a solver is chosen:
    #: an interior-point solver's cost grows like the sixth power of the LMI size.
    max_interior_point_lmi = 100

    def map_shape(self, problem: Any) -> tuple[int, int, int]:
        """``(T + 1, rows, cols)`` of the map whose norm this objective bounds, from declared sizes only."""
        from slspy.synthesis.sls.hinf.reduction import map_size

        rows, cols = map_size(self, problem.system)
        return problem.horizon + 1, rows, cols

    def conic_cost(self, problem: Any) -> tuple[float, float]:
        r"""``(seconds, bytes)`` that the LMI of :meth:`compose` adds to a conic solve (the ``"cvxpy"`` path).

        The LMI has size ``D = T s + rows + cols`` (``s = min(rows, cols)``) and ``n = D (D + 1) / 2``
        entries. Clarabel (up to :attr:`max_interior_point_lmi`) keeps a dense ``n x n`` scaling block:
        about ``52 n^2`` bytes and ``4e-10 n^3`` seconds (measured on the scalar LMIs of
        ``benchmarks/hinf.py``, 2 cores). SCS above it: about ``400`` bytes per entry for cvxpy's
        canonicalization plus the eigendecomposition workspace, and 5000 iterations of one
        ``D x D`` eigendecomposition (``1e-9 D^3`` seconds) each.
        """
        taps, rows, cols = self.map_shape(problem)
        size = float((taps - 1) * min(rows, cols) + rows + cols)
        n = size * (size + 1.0) / 2.0
        solver = problem.solver.upper() if isinstance(problem.solver, str) else None
        if solver == "CLARABEL" or (solver is None and size <= self.max_interior_point_lmi):
            return 4e-10 * n**3, 52.0 * n * n
        return 5000 * 1e-9 * size**3, 400.0 * n + 32.0 * size * size

    def preferred_solver(self, phi: SLSVariables) -> tuple[str, dict[str, Any]]:
        _, _, (rows, cols) = closed_loop_map(phi, **self.weights)
        size = phi.horizon * min(rows, cols) + rows + cols
        if size > self.max_interior_point_lmi:
            return "SCS", {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200_000}
        if not phi.state_feedback:
            return "CLARABEL", {"static_regularization_constant": 1e-7}
        return "CLARABEL", {}

    def report(self, phi: SLSVariables) -> dict[str, Any]:
        from slspy.fir import fir_hinf_norm

        M, c, shape = closed_loop_map(phi, **self.weights)
        return {"hinf_norm": fir_hinf_norm(_fir_values(phi, M, c, shape))}


class L1(SLSObjective):
    r"""The l1 norm (l-infinity to l-infinity induced norm) of the closed-loop map ``w -> z``.

    .. math:: g(\Phi, h) = \max_i \sum_{\tau=0}^{T} \sum_j |G[\tau]_{ij}| + h

    the largest absolute row sum of :math:`[G[0]\ G[1] \cdots G[T]]` (worst-case
    peak-to-peak gain), as an epigraph over the non-zero entries of ``G``.
    ``G`` and the optional weights are as in :class:`HInf`. State and output
    feedback. ``result.info["l1_norm"]`` is the designed map's value.

    See Also
    --------
    HInf : the worst-case energy gain.
    slspy.fir.fir_l1_norm : the same norm of a given FIR map.

    Examples
    --------
    The optimum is the largest absolute row sum of ``[G[0] ... G[T]]``:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4)
    >>> from slspy.sls import L1
    >>> result = (SLS(horizon=6) + L1()).solve(plant)
    >>> G = np.concatenate([result.maps["x"], result.maps["u"]], axis=1)
    >>> bool(np.isclose(result.objective_value, np.abs(G).sum(axis=(0, 2)).max(), rtol=1e-6))
    True
    """

    parametrization = "sls"

    column_coupling = ("L1 (the l1 norm of the closed-loop map, a maximum over its rows of sums along the rows) "
                       "couples the columns")

    def __init__(self, *, C1: Any = None, D12: Any = None, B1: Any = None, D21: Any = None, D11: Any = None):
        self.weights = _weights(C1, D12, B1, D21, D11, type(self).__name__)

    def compose(self, phi: SLSVariables, h: Any) -> Any:
        import cvxpy as cp

        M, c, (rows, cols) = closed_loop_map(phi, **self.weights)
        M = sp.csr_array(M)
        M.eliminate_zeros()
        keep = np.flatnonzero((np.diff(M.indptr) > 0) | (c != 0))
        if keep.size == 0:
            return h
        row_of = (keep // cols) % rows  # output row i of each kept entry
        S = sp.csr_array((np.ones(keep.size), (row_of, np.arange(keep.size))), shape=(rows, keep.size))
        absg = cp.abs(phi.expression(sp.csr_array(M[keep]), c[keep]))
        return cp.max(S @ absg) + h

    def report(self, phi: SLSVariables) -> dict[str, Any]:
        M, c, shape = closed_loop_map(phi, **self.weights)
        return {"l1_norm": fir_l1_norm(_fir_values(phi, M, c, shape))}


def _nonneg_weight(weight: Any, name: str) -> np.ndarray:
    w = as_real_array(weight, name)
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InvalidValueError(f"{name} must be finite and >= 0.")
    return w


class ElementwiseL1(SLSObjective):
    r"""Sparsity-promoting sum of absolute entries of the closed-loop maps.

    .. math:: g(\Phi, h) = \sum_{\text{maps}} \sum_{\tau, i, j} W[\tau, i, j]\, |\Phi[\tau]_{ij}| + h

    Parameters
    ----------
    name : str, optional
        One map (``"x"``, ``"u"``, ``"xx"``, ``"ux"``, ``"xy"``, ``"uy"``);
        default every map of the problem (all four in output feedback).
    weight : float or array_like, default 1
        Non-negative; an array broadcasts to ``(T+1, rows, cols)`` of the
        named map (arrays need ``name``).

    See Also
    --------
    ActuatorNorm : sparsity by actuator (rows) instead of by entry.
    slspy.sls.Locality : structural zeros instead of penalized ones.

    Examples
    --------
    With H2, the optimum is ``sum ||G[k]||_F^2 + w sum |Phi|`` at the designed maps:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4)
    >>> from slspy.sls import ElementwiseL1
    >>> result = (SLS(horizon=6) + H2() + ElementwiseL1(weight=0.1)).solve(plant)
    >>> x, u = result.maps["x"], result.maps["u"]
    >>> by_hand = (x ** 2).sum() + (u ** 2).sum() + 0.1 * (abs(x).sum() + abs(u).sum())
    >>> bool(np.isclose(result.objective_value, by_hand, rtol=1e-6))
    True
    """

    parametrization = "sls"

    def __init__(self, name: str | None = None, *, weight: Any = 1.0) -> None:
        if name is not None and not isinstance(name, str):
            raise InvalidValueError(f"name must be a map name such as 'x' or 'u'; got {name!r}.")
        self.name = name
        self.weight = _nonneg_weight(weight, "weight")
        if name is None and self.weight.ndim > 0:
            raise InvalidValueError("an array weight needs the map it applies to: pass name='x', 'u', ... .")

    def __repr__(self) -> str:
        return f"ElementwiseL1(name={self.name!r})"

    def compose_columns(self, system: Any, horizon: int, h: ColumnObjective) -> ColumnObjective:
        # a sum over entries, hence over columns
        return h.plus(ColumnObjective(l1=((1.0, self.name, self.weight),)))

    def _parts(self, phi: SLSVariables) -> tuple[np.ndarray, np.ndarray]:
        """Indices into ``v`` and their weights."""
        names = list(phi.maps) if self.name is None else [phi[self.name].name]
        idx, wts = [], []
        for name in names:
            fmap = phi[name]
            try:
                w = np.broadcast_to(self.weight, fmap.shape)
            except ValueError:
                raise DimensionError(
                    f"weight of shape {self.weight.shape} does not broadcast to Phi_{name}'s {fmap.shape}."
                ) from None
            idx.append(fmap.offset + np.arange(fmap.size))
            wts.append(w[fmap.mask])
        return np.concatenate(idx), np.concatenate(wts)

    def compose(self, phi: SLSVariables, h: Any) -> Any:
        import cvxpy as cp

        idx, w = self._parts(phi)
        keep = w != 0
        if not np.any(keep):
            return h
        return cp.sum(cp.multiply(w[keep], cp.abs(phi.variable[idx[keep]]))) + h


class ActuatorNorm(SLSObjective):
    r"""Group norm for actuator selection (regularization for sparse actuation).

    .. math:: g(\Phi, h) = \sum_{i=1}^{m} w_i \,\big\| \text{row}_i\, [\Phi_u[0] \cdots \Phi_u[T]] \big\|_{p} + h

    in state feedback, and with the rows of
    :math:`[\Phi_{ux}[\tau]\ \Phi_{uy}[\tau]]` stacked over ``tau`` in output
    feedback: a zero group means actuator ``i`` is never used. ``p = ord``
    (2 by default, the group lasso; 1 or ``inf`` also allowed); ``weight`` is
    a scalar or one non-negative weight per actuator.
    ``result.info["actuator_norms"]`` holds the per-actuator norms of the design.

    See Also
    --------
    ElementwiseL1 : entry-wise sparsity.
    slspy.sls.rfd_actuator_selection : actuator selection by reweighting.

    Examples
    --------
    With H2, the optimum is ``sum ||G[k]||_F^2 + w sum_i ||row_i [Phi_u[0] ... Phi_u[T]]||_2``:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4)
    >>> from slspy.sls import ActuatorNorm
    >>> result = (SLS(horizon=6) + H2() + ActuatorNorm(weight=0.5)).solve(plant)
    >>> x, u = result.maps["x"], result.maps["u"]
    >>> rows = np.linalg.norm(u.transpose(1, 0, 2).reshape(4, -1), axis=1)
    >>> bool(np.isclose(result.objective_value, (x ** 2).sum() + (u ** 2).sum() + 0.5 * rows.sum(), rtol=1e-6))
    True
    """

    parametrization = "sls"

    column_coupling = "ActuatorNorm is a group norm on the rows of Phi_u across all columns, which couples the columns"

    def __init__(self, *, weight: Any = 1.0, ord: float = 2) -> None:
        self.weight = _nonneg_weight(weight, "weight")
        if self.weight.ndim > 1:
            raise DimensionError(f"weight must be a scalar or a vector (one per actuator); got {self.weight.shape}.")
        if isinstance(ord, bool) or not isinstance(ord, numbers.Real) or float(ord) not in (1.0, 2.0, np.inf):
            raise InvalidValueError(f"ord must be 1, 2 or numpy.inf; got {ord!r}.")
        self.ord = float(ord)

    def __repr__(self) -> str:
        return f"ActuatorNorm(ord={self.ord:g})"

    @staticmethod
    def _names(phi: SLSVariables) -> list[str]:
        return ["u"] if phi.state_feedback else ["ux", "uy"]

    def _weights_for(self, m: int) -> np.ndarray:
        if self.weight.ndim == 1 and self.weight.size != m:
            raise DimensionError(f"weight must have one entry per actuator ({m}); got {self.weight.size}.")
        return np.broadcast_to(self.weight, (m,))

    def compose(self, phi: SLSVariables, h: Any) -> Any:
        import cvxpy as cp

        names = self._names(phi)
        m = phi[names[0]].shape[1]
        w = self._weights_for(m)
        groups: list[list[np.ndarray]] = [[] for _ in range(m)]
        for name in names:
            fmap = phi[name]
            _, rows, cols = fmap.shape
            flat = np.flatnonzero(fmap.mask.ravel())
            row_of = (flat // cols) % rows
            cols_v = fmap.offset + np.arange(flat.size)
            for i in range(m):
                groups[i].append(cols_v[row_of == i])
        members = [np.concatenate(g) for g in groups]
        active = [i for i in range(m) if members[i].size and w[i] != 0]
        if not active:
            return h
        width = max(members[i].size for i in active)
        r_idx = np.concatenate([k * width + np.arange(members[i].size) for k, i in enumerate(active)])
        c_idx = np.concatenate([members[i] for i in active])
        S = sp.csr_array((np.ones(c_idx.size), (r_idx, c_idx)), shape=(len(active) * width, phi.n_variables))
        X = cp.reshape(phi.expression(S), (len(active), width), order="C")
        p = np.inf if self.ord == np.inf else int(self.ord)
        return w[active] @ cp.norm(X, p, axis=1) + h

    def values(self, phi: SLSVariables) -> np.ndarray:
        """Per-actuator norms of the solved maps."""
        blocks = np.concatenate([phi.value(n) for n in self._names(phi)], axis=2)  # (T+1, m, *)
        rows = np.moveaxis(blocks, 1, 0).reshape(blocks.shape[1], -1)
        return np.linalg.norm(rows, ord=self.ord, axis=1)

    def report(self, phi: SLSVariables) -> dict[str, Any]:
        return {"actuator_norms": self.values(phi)}
