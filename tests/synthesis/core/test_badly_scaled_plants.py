"""Badly scaled plants on every solve path, judged relative to the data.

The plants are state feedback with ``B1 = I``, ``C1 = [I; 0]``, ``D12 = d12 [0; I]`` and ``B2 = s I``, so that
the H2 objective is ``sum_tau ||Phi_x[tau]||_F^2 + d12^2 ||Phi_u[tau]||_F^2`` under
``Phi_x[tau+1] = A Phi_x[tau] + s Phi_u[tau]``, ``Phi_x[1] = I``, ``Phi_x[T+1] = 0`` (and the supports of a locality).

**Exact mapping.** With ``d12 = s`` the substitution ``Psi_u = s Phi_u`` turns the problem into the unscaled one
(``B2 = I``, ``D12 = [0; I]``) in ``(Phi_x, Psi_u)``, term by term and support by support (``B2 = s I`` has the
sparsity of ``I``): the optimum of the scaled problem is ``Phi_x`` of the unscaled one, ``Phi_u / s``, with the same
objective. With ``d12 = 1`` nothing maps; the reference below solves it directly.

**Reference** (independent of the library's solvers): per column ``j``, the inputs are eliminated,
``u_tau = (x_{tau+1} - A x_tau) / s`` on the input support and ``x_{tau+1} - A x_tau = 0`` off it, leaving an
equality-constrained least-squares problem in the free states ``x_2..x_T`` only (weights ``d12 / s``), solved by a
dense null-space method with numpy's SVD least squares. No KKT system, no conic solver and no equilibration.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as la
import scipy.linalg as sla
from sls_helpers import assert_output_feedback_realization, impulse_responses

import slspy
from slspy.exceptions import InfeasibleError, NotSupportedError
from slspy.sls import H2, SLS, ElementwiseL1, HorizonWarning, Locality, locality_patterns
from slspy.synthesis.core.paths import Cost, SolvePath

A_SMALL = np.array([[0.5, 0.1], [0.1, 0.5]])
SCALES = [1e-6, 1e-7, 1e-8]


def _plant(A, s, d12):
    n = A.shape[0]
    return slspy.LTISystem(A=A, B1=np.eye(n), B2=s * np.eye(n), C1=np.vstack([np.eye(n), np.zeros((n, n))]),
                           D12=d12 * np.vstack([np.zeros((n, n)), np.eye(n)]))


def _reference(A, s, d12, T, px=None, pu=None):
    """``(Phi_x, Phi_u, objective)`` of the plant above by eliminating the inputs (see the module docstring).

    ``px[t]``/``pu[t]``: boolean supports of ``Phi_x``/``Phi_u`` at ``tau = t + 1`` (``None``: full).
    """
    n = A.shape[0]
    px = [np.ones((n, n), bool)] * T if px is None else [np.asarray(p.toarray() if hasattr(p, "toarray") else p)
                                                         for p in px]
    pu = [np.ones((n, n), bool)] * T if pu is None else [np.asarray(p.toarray() if hasattr(p, "toarray") else p)
                                                         for p in pu]
    w = d12 / s
    X = np.zeros((T + 1, n, n))
    U = np.zeros((T + 1, n, n))
    total = 0.0
    for j in range(n):
        # unknowns: x_tau[i] for tau = 2..T on the support; x_1 = e_j
        idx = [np.flatnonzero(px[t][:, j]) for t in range(T)]  # idx[t]: support at tau = t + 1
        offs = np.cumsum([0] + [idx[t].size for t in range(1, T)])
        k = int(offs[-1])

        def embed(t, _idx=idx, _offs=offs, _k=k, _j=j):
            """x_{t+1} = M z + c as (M, c), t = 0..T (tau = t + 1; x_{T+1} = 0)."""
            M, c = np.zeros((n, _k)), np.zeros(n)
            if t == 0:
                c[_j] = 1.0
            elif t < T:
                M[_idx[t], _offs[t - 1] + np.arange(_idx[t].size)] = 1.0
            return M, c

        cons, cons_rhs, cost, cost_rhs = [], [], [np.eye(k)], [np.zeros(k)]
        for t in range(T):  # r_tau = x_{tau+1} - A x_tau, tau = t + 1
            M1, c1 = embed(t + 1)
            M0, c0 = embed(t)
            G, h = M1 - A @ M0, c1 - A @ c0
            on = pu[t][:, j]
            cons.append(G[~on])
            cons_rhs.append(-h[~on])
            cost.append(w * G[on])
            cost_rhs.append(-w * h[on])
        C, d = np.vstack(cons), np.concatenate(cons_rhs)
        z0 = np.linalg.lstsq(C, d, rcond=None)[0] if C.size else np.zeros(k)
        assert np.allclose(C @ z0, d, atol=1e-12), "the reference problem is infeasible"
        N = sla.null_space(C) if C.size else np.eye(k)
        M, c = np.vstack(cost), np.concatenate(cost_rhs)
        y = np.linalg.lstsq(M @ N, c - M @ z0, rcond=None)[0]
        z = z0 + N @ y
        for t in range(T):
            Mx, cx = embed(t)
            X[t + 1, :, j] = Mx @ z + cx
        for t in range(T):
            U[t + 1, :, j] = (X[t + 2, :, j] if t + 1 < T else 0.0) - A @ X[t + 1, :, j]
        U[:, :, j] /= s
        total += float(np.sum(X[:, :, j] ** 2) + d12**2 * np.sum(U[:, :, j] ** 2))
    return X, U, total


def _check(result, s, want_x, want_u, want_value, *, tol, value_tol=None):
    """The maps (``Phi_u`` in the unscaled plant's units, ``s Phi_u``) to ``tol``, the objective to ``value_tol``."""
    px, pu = np.asarray(result.maps["x"]), np.asarray(result.maps["u"])
    np.testing.assert_allclose(px, want_x, rtol=0, atol=tol)
    np.testing.assert_allclose(s * pu, s * want_u, rtol=0, atol=tol)
    assert result.objective_value == pytest.approx(want_value, rel=tol if value_tol is None else value_tol)


def _simulate(system, result, s, T):
    """Closed loop (impulses on every disturbance): the states follow Phi_x, the inputs Phi_u (then 0)."""
    x, u = impulse_responses(system, result.controller, horizon=T + 3)
    n = system.n_states
    full_x, full_u = np.zeros((T + 3, n, n)), np.zeros((T + 3, n, n))
    full_x[: T + 1], full_u[: T + 1] = np.asarray(result.maps["x"]), np.asarray(result.maps["u"])
    np.testing.assert_allclose(x, np.transpose(full_x, (0, 2, 1)), rtol=0, atol=1e-9)
    np.testing.assert_allclose(s * u, s * np.transpose(full_u, (0, 2, 1)), rtol=0, atol=1e-9)


#: Clarabel to tight tolerances (as in test_direct.py): the maps to about 1e-6, the objective to about 1e-9
TIGHT = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-10}


def _sls(method, T):
    """``SLS(horizon=T, method=method)``; Clarabel, when used, to tight tolerances."""
    return SLS(horizon=T, method=method, solver_options=TIGHT if method in ("cvxpy", "auto") else None)


#: (method, tolerance of the maps, of the objective)
TWO_STATE_METHODS = [("auto", 1e-9, 1e-12), ("direct-kkt", 1e-9, 1e-12), ("direct-columns", 1e-9, 1e-12),
                     ("direct-riccati", 1e-9, 1e-12), ("cvxpy", 1e-5, 1e-8)]


@pytest.mark.parametrize("s", SCALES)
def test_two_state_plant_with_scaled_inputs_maps_back_exactly(s):
    """Reproduction: A = [[.5,.1],[.1,.5]], B2 = s I (s = 1e-6..1e-8), T = 3: direct-columns raised
    "InfeasibleError ... relax the locality" (there is no locality), and with D12 scaled too it returned wrong
    maps (objective 2.53 or 0.0 instead of 2.28). Every path now answers, and with D12 = s [0; I] its answer is the
    unscaled problem's mapped back: Phi_x identical, Phi_u = Phi_u(unscaled) / s (module docstring)."""
    T = 3
    want_x, want_u, want_value = _reference(A_SMALL, s, s, T)
    unscaled_x, unscaled_u, unscaled_value = _reference(A_SMALL, 1.0, 1.0, T)
    np.testing.assert_allclose(want_x, unscaled_x, atol=1e-12)  # the mapping, on the reference itself
    np.testing.assert_allclose(s * want_u, unscaled_u, atol=1e-12)
    system = _plant(A_SMALL, s, s)
    for method, tol, value_tol in TWO_STATE_METHODS:
        unscaled = (_sls(method, T) + H2()).solve(_plant(A_SMALL, 1.0, 1.0))
        result = (_sls(method, T) + H2()).solve(system)
        assert result.status == "optimal", method
        _check(result, s, want_x, want_u, want_value, tol=tol, value_tol=value_tol)
        _check(unscaled, 1.0, unscaled_x, unscaled_u, unscaled_value, tol=tol, value_tol=value_tol)
        # the unscaled solution mapped back, by the same path
        _check(result, s, np.asarray(unscaled.maps["x"]), np.asarray(unscaled.maps["u"]) / s,
               unscaled.objective_value, tol=tol, value_tol=value_tol)
        _simulate(system, result, s, T)


@pytest.mark.parametrize("s", SCALES)
def test_two_state_plant_with_tiny_inputs_and_unit_input_weight(s):
    """Reproduction (case 1, D12 = [0; I] unscaled): SLS(horizon=3, method='direct-columns') + H2()
    raised InfeasibleError for B2 = 1e-6..1e-8 I, and method='cvxpy' a 'badly scaled' SolverError for 1e-7, 1e-8.
    The optimum (inputs of 1/s) against the reference."""
    T = 3
    want_x, want_u, want_value = _reference(A_SMALL, s, 1.0, T)
    system = _plant(A_SMALL, s, 1.0)
    for method, tol, value_tol in TWO_STATE_METHODS:
        # inputs of 1/s to reach 0 in 3 steps: ~1e10-1e14 times the LQR optimum, which the solve says
        with pytest.warns(HorizonWarning, match="times the infinite-horizon LQR optimum"):
            result = (_sls(method, T) + H2()).solve(system)
        assert result.status == "optimal", method
        _check(result, s, want_x, want_u, want_value, tol=tol, value_tol=value_tol)
        _simulate(system, result, s, T)


CHAIN_METHODS = [("auto", 1e-9, 1e-12), ("direct-kkt", 1e-9, 1e-12), ("direct-columns", 1e-9, 1e-12),
                 ("cvxpy", 1e-5, 1e-8)]


def _chain(s, d12):
    base = slspy.systems.chain(50)
    d = base.dense
    return slspy.LTISystem(A=d("A"), B1=d("B1"), B2=s * d("B2"), C1=d("C1"), D12=d12 * d("D12"))


@pytest.fixture(scope="module")
def chain_supports():
    A = slspy.systems.chain(50).dense("A")
    return locality_patterns(A, np.eye(50), horizon=10, d=4, comm_speed=1.0, act_delay=0.0)  # Locality's defaults


@pytest.mark.parametrize("s", SCALES)
def test_localized_chain_with_scaled_inputs_maps_back_exactly(s, chain_supports):
    """Reproduction: chain(50) with B2 = 1e-8 I and Locality(d=4), H2, T = 10: the default path raised
    "InfeasibleError: the achievability/locality equations of column 0 have no solution (residual inf)"; the same
    problem with B2 = I solves. With D12 = s [0; I] every path returns the unscaled maps mapped back."""
    T = 10
    assert np.allclose(slspy.systems.chain(50).dense("C1"), np.vstack([np.eye(50), np.zeros((50, 50))]))
    px, pu = chain_supports
    want_x, want_u, want_value = _reference(slspy.systems.chain(50).dense("A"), s, s, T, px, pu)
    system = _chain(s, s)
    for method, tol, value_tol in CHAIN_METHODS:
        unscaled = (_sls(method, T) + H2() + Locality(d=4)).solve(_chain(1.0, 1.0))
        result = (_sls(method, T) + H2() + Locality(d=4)).solve(system)
        assert result.status == "optimal", method
        _check(result, s, want_x, want_u, want_value, tol=tol, value_tol=value_tol)
        _check(result, s, np.asarray(unscaled.maps["x"]), np.asarray(unscaled.maps["u"]) / s,
               unscaled.objective_value, tol=tol, value_tol=value_tol)
        if method == "auto":
            _simulate(system, result, s, T)


def test_localized_chain_with_tiny_inputs_and_unit_input_weight(chain_supports):
    """Reproduction (case 2 as first stated, D12 unscaled): chain(50), B2 = 1e-8 I, Locality(d=4): "residual
    inf" on the default path, SolverError on direct-kkt and cvxpy. Every path now answers the reference."""
    T, s = 10, 1e-8
    px, pu = chain_supports
    want_x, want_u, want_value = _reference(slspy.systems.chain(50).dense("A"), s, 1.0, T, px, pu)
    system = _chain(s, 1.0)
    for method, tol, value_tol in CHAIN_METHODS:
        result = (_sls(method, T) + H2() + Locality(d=4)).solve(system)
        assert result.status == "optimal", method
        _check(result, s, want_x, want_u, want_value, tol=tol, value_tol=value_tol)
    _simulate(system, result, s, T)


@pytest.mark.parametrize("s", [1.0, 1e-8])
def test_a_genuinely_infeasible_locality_is_still_infeasible(s):
    """Balancing must not hide a real infeasibility: on the fully actuated chain, Locality(d=1) keeps Phi_x and
    Phi_u diagonal, but A Phi_x[1] = A has off-diagonal entries that no diagonal B2 Phi_u[1] cancels (the
    reference: the equation of entry (1, 0) at tau = 1 reads 0 = A[1, 0] Phi_x[1][0, 0] = 0.1 with Phi_x[1] = I).
    Every path says InfeasibleError, and the message names the locality that helps."""
    system = _chain(s, s)
    assert system.dense("A")[1, 0] != 0
    for method in ("auto", "direct-kkt", "direct-columns", "cvxpy"):
        with pytest.raises(InfeasibleError, match="d=2") as info:
            (SLS(horizon=6, method=method) + H2() + Locality(d=1)).solve(system)
        assert info.value.failing == ("column", 0), method


class _FalselyInfeasible(SolvePath):
    """A path that calls every problem infeasible (a stand-in for a numerical failure)."""

    name = "falsely-infeasible"
    family = "direct"

    def accepts(self, problem):
        return None

    def estimate(self, problem):
        return Cost(0.0, 0.0)

    def solve(self, problem):
        raise InfeasibleError("no solution (residual inf): relax the locality (larger d)")


def test_a_false_infeasibility_is_declined_and_the_next_path_answers():
    """A path's InfeasibleError on a problem the rank tests find feasible is a numerical failure: with method='auto'
    the next path answers; alone, the error says so and does not tell to relax a locality that does not exist."""

    class Checked(SLS):
        pass

    Checked.register_path(_FalselyInfeasible())
    system = _plant(A_SMALL, 1e-8, 1e-8)
    result = (Checked(horizon=3) + H2()).solve(system)
    want_x, want_u, want_value = _reference(A_SMALL, 1e-8, 1e-8, 3)
    _check(result, 1e-8, want_x, want_u, want_value, tol=1e-9, value_tol=1e-12)
    assert "numerical failure" in result.info["rejected"]["falsely-infeasible"]
    with pytest.raises(NotSupportedError, match="numerical failure"):
        (SLS(horizon=3, method=_FalselyInfeasible()) + H2()).solve(system)
    # with a locality, the per-column rank test on the supports decides the same
    chain = _chain(1e-8, 1e-8)
    with pytest.raises(NotSupportedError, match="on its support"):
        (SLS(horizon=10, method=_FalselyInfeasible()) + H2() + Locality(d=4)).solve(chain)


def test_without_a_locality_the_message_does_not_mention_one():
    """Reproduction: with no locality at all, the infeasibility message said 'relax the locality (larger d)'. A
    single input on a 2-state plant needs two steps (deadbeat index 2): T = 1 is genuinely infeasible."""
    A = np.array([[0.5, 1.0], [0.0, 0.5]])
    system = slspy.LTISystem(A=A, B1=np.eye(2), B2=1e-8 * np.array([[0.0], [1.0]]), C1=np.eye(2),
                             D12=np.zeros((2, 1)))
    for method in ("auto", "direct-kkt", "cvxpy"):
        with pytest.raises(InfeasibleError) as info:
            (SLS(horizon=1, method=method) + H2()).solve(system)
        message = str(info.value)
        assert "locality" not in message and "T = 2" in message, message


def _output_feedback(n, s, *, sigma=0.5):
    """The paper's LQG chain (B1 = [I 0], D21 = [0 sigma I], C2 = I) with B2 = s I and D12 = s [0; I]."""
    base = slspy.systems.chain(n)
    eye, zero = np.eye(n), np.zeros((n, n))
    return slspy.LTISystem(A=base.A, B1=np.hstack([eye, zero]), B2=s * eye, C1=np.vstack([eye, zero]),
                           D12=s * np.vstack([zero, eye]), C2=eye, D21=np.hstack([zero, sigma * eye]))


@pytest.mark.parametrize("s", [1e-6, 1e-8])
def test_output_feedback_with_scaled_inputs_maps_back_exactly(s):
    """Reproduction: output feedback (chain(8), T = 8) with B2 = s I, D12 = s [0; I]: direct-kkt returned 11.13
    (B2 = 1e-6 I) and cvxpy 11.51 (1e-8), both "optimal", for 10.78; with D12 unscaled all paths said infeasible at
    1e-8. Max-norm equilibration cannot see the size of Phi_ux, Phi_uy (their second achievability equation is
    homogeneous); the plant's units (1 / max|B2[:, k]|) give it. As in state feedback, Psi = s Phi_u turns the
    problem into the unscaled one: Phi_xx, Phi_xy identical, Phi_ux, Phi_uy divided by s. The reference: the unscaled
    problem by the two-sided projection (a conjugate-gradient method, no KKT system, no conic solver)."""
    n, T = 8, 8
    want = (SLS(horizon=T, method="direct-twosided") + H2()).solve(_output_feedback(n, 1.0))
    system = _output_feedback(n, s)
    # auto: the two-sided projection, or Clarabel when it declines (B2 = 1e-8 I)
    for method, tol, value_tol in [("auto", 1e-5, 1e-8), ("direct-kkt", 1e-8, 1e-10), ("cvxpy", 1e-5, 1e-8)]:
        result = (_sls(method, T) + H2()).solve(system)
        assert result.status == "optimal", method
        for name in ("xx", "xy"):
            np.testing.assert_allclose(np.asarray(result.maps[name]), np.asarray(want.maps[name]), rtol=0, atol=tol)
        for name in ("ux", "uy"):
            np.testing.assert_allclose(s * np.asarray(result.maps[name]), np.asarray(want.maps[name]), rtol=0,
                                       atol=tol)
        assert result.objective_value == pytest.approx(want.objective_value, rel=value_tol)
    assert_output_feedback_realization(system, result, sigma=0.5, horizon=T + 3, atol=1e-7)


def test_conic_column_subproblems_with_scaled_inputs():
    """Reproduction: H2 + ElementwiseL1 on Phi_x, chain(50), Locality(d=4), B2 = 1e-8 I: the local conic problems
    (cvxpy-columns) were called infeasible by Clarabel with D12 unscaled ("9 column subproblem(s), infeasible"), and
    the centralized cvxpy path said 'badly scaled'. An l1 term on Phi_x alone keeps the exact mapping (Phi_x is
    unchanged by the substitution). The reference: the problem solved centrally (decomposition=False: one conic
    problem, not the column subproblems), unscaled for D12 = s, on the same plant for D12 = [0; I]."""
    T, s = 10, 1e-8

    def solve(system, **kw):
        alg = SLS(horizon=T, solver_options=TIGHT, **kw) + H2() + 0.1 * ElementwiseL1("x") + Locality(d=4)
        return alg.solve(system)

    want = solve(_chain(1.0, 1.0), method="cvxpy", decomposition=False)
    result = solve(_chain(s, s), method="cvxpy-columns")
    assert result.status == "optimal"
    np.testing.assert_allclose(np.asarray(result.maps["x"]), np.asarray(want.maps["x"]), rtol=0, atol=1e-6)
    np.testing.assert_allclose(s * np.asarray(result.maps["u"]), np.asarray(want.maps["u"]), rtol=0, atol=1e-6)
    assert result.objective_value == pytest.approx(want.objective_value, rel=1e-8)
    system = _chain(s, 1.0)
    want = solve(system, method="cvxpy", decomposition=False)
    result = solve(system, method="cvxpy-columns")
    assert result.status == want.status == "optimal"
    assert result.objective_value == pytest.approx(want.objective_value, rel=1e-7)
    np.testing.assert_allclose(np.asarray(result.maps["x"]), np.asarray(want.maps["x"]), rtol=0, atol=1e-5)
    _simulate(system, result, s, T)


# -- the Riccati residual check ----------------------------------------------------------------------------------------


def test_riccati_blocked_residual_check_on_a_badly_scaled_plant():
    """The blocked residual check (several blocks of taps at ``T = 6000`` on 8 states) still certifies the
    recursion on ``B2 = 1e-3 I`` (inputs of 1e3): the path is ``direct-riccati`` (not declined) and the cost
    equals ``trace(B1' P B1)`` from scipy's DARE (the FIR optimum tends to it with the horizon)."""
    base = slspy.systems.chain(8)
    n = 8
    eye, zero = np.eye(n), np.zeros((n, n))
    plant = slspy.LTISystem(A=base.dense("A"), B1=eye, B2=1e-3 * eye, C1=np.vstack([eye, zero]),
                            D12=np.vstack([zero, eye]))
    result = (SLS(horizon=6000) + H2()).solve(plant)
    assert result.info["path"] == "direct-riccati"
    d = plant.dense
    P = la.solve_discrete_are(d("A"), d("B2"), d("C1").T @ d("C1"), d("D12").T @ d("D12"))
    assert result.objective_value == pytest.approx(float(np.trace(P)), rel=1e-9)
