"""Synthesis diagnostics: scaling, blind objectives, why a problem is infeasible, huge requests."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
import scipy.linalg as sla
from sls_helpers import lqr_cost

import slspy
from slspy.analysis import deadbeat_index, uncontrollable_modes
from slspy.exceptions import DegenerateProblemWarning, DimensionError, InfeasibleError, ResourceLimitError
from slspy.sls import H2, SLS, HorizonWarning, Locality, SupportMask, locality_patterns

A_SMALL = np.array([[0.5, 0.1], [0.1, 0.5]])


def _plant(A, B2, **kw):
    n, m = np.shape(B2)
    return slspy.LTISystem(A=A, B2=B2, B1=np.eye(n), C1=np.vstack([np.eye(n), np.zeros((m, n))]),
                           D12=np.vstack([np.zeros((n, m)), np.eye(m)]), **kw)


def _scaled_reference(A, s, T):
    """FIR state-feedback H2 with B2 = s I, C1 = [I; 0], D12 = [0; I], B1 = I, by an unconstrained parametrization.

    With B2 = s I the inputs are determined by the states: ``u[t] = (x[t+1] - A x[t]) / s``
    (``x[1] = e_j``, ``x[T+1] = 0``), so each column is a weighted least-squares problem in
    ``x[2..T]`` alone (no equality constraints, unlike the solver's formulation), solved by QR.
    """
    n = A.shape[0]
    total = 0.0
    for j in range(n):
        k = T - 1  # free states x[2..T]
        rows, rhs = [], []
        # ||x[t]||^2 for t = 2..T
        rows.append(np.eye(n * k))
        rhs.append(np.zeros(n * k))
        # ||u[t]||^2 = ||x[t+1] - A x[t]||^2 / s^2, t = 1..T
        for t in range(1, T + 1):
            row = np.zeros((n, n * k))
            b = np.zeros(n)
            if t + 1 <= T:
                row[:, (t - 1) * n:t * n] += np.eye(n)  # x[t+1] is free index t-1
            if t == 1:
                b = A[:, j]  # x[1] = e_j is known: the residual is x[2] - A e_j
            else:
                row[:, (t - 2) * n:(t - 1) * n] -= A
            rows.append(row / s)
            rhs.append(b / s)
        M, c = np.vstack(rows), np.concatenate(rhs)
        z, *_ = np.linalg.lstsq(M, c, rcond=None)
        total += 1.0 + float(np.sum((M @ z - c) ** 2))
    return total


@pytest.mark.parametrize("scale", [1e-8, 1e-7, 1e-6, 1e3])
def test_badly_scaled_plant_is_solved_not_declared_infeasible(scale):
    """Reproduction: A = [[.5,.1],[.1,.5]], B2 = 1e-8 I gave InfeasibleError at T = 3 on every path (1e-7: an
    inaccurate KKT solve). The equations are balanced before feasibility is judged."""
    system = _plant(A_SMALL, scale * np.eye(2))
    want = _scaled_reference(A_SMALL, scale, 3)
    # T = 3 with inputs of 1/scale costs ~1e10-1e14 times the LQR optimum (scipy's DARE), which the solve says
    far = want > SLS.horizon_gap * lqr_cost(system)
    assert far == (scale < 1)
    for method in ("auto", "direct-kkt", "direct-columns", "direct-riccati"):
        with pytest.warns(HorizonWarning, match="times the infinite-horizon LQR optimum") if far else \
                warnings.catch_warnings():
            result = (SLS(horizon=3, method=method) + H2()).solve(system)
        assert result.status == "optimal"
        assert result.objective_value == pytest.approx(want, rel=1e-9)
        # the maps are achievable: Phi_x[t+1] = A Phi_x[t] + B2 Phi_u[t], Phi_x[T+1] = 0
        px, pu = np.asarray(result.maps["x"]), np.asarray(result.maps["u"])
        for t in range(1, 4):
            nxt = px[t + 1] if t < 3 else np.zeros((2, 2))
            assert np.allclose(nxt, A_SMALL @ px[t] + scale * np.eye(2) @ pu[t], atol=1e-9 * max(1, 1 / scale))


@pytest.mark.parametrize("scale", [1e-8, 1e-7, 1e-6])
def test_a_conic_solver_answers_a_badly_scaled_plant(scale):
    """Reproduction: method='cvxpy' said InfeasibleError for B2 = 1e-8 I (then a typed 'badly scaled' SolverError);
    the equations do have a solution. On balanced variables with the objective normalized (its largest curvature
    about 1) Clarabel answers, to its tolerance."""
    system = _plant(A_SMALL, scale * np.eye(2))
    with pytest.warns(HorizonWarning):  # T = 3 is far from the LQR optimum on this plant
        result = (SLS(horizon=3, method="cvxpy") + H2()).solve(system)
    assert result.status == "optimal"
    assert result.objective_value == pytest.approx(_scaled_reference(A_SMALL, scale, 3), rel=1e-6)


@pytest.mark.parametrize(
    "kw, why",
    [
        (dict(), "no performance outputs"),
        (dict(C1=np.eye(2)), "no disturbances"),
        (dict(C1=np.zeros((2, 2)), B1=np.eye(2)), "does not depend"),
        (dict(C1=np.eye(2), B1=np.zeros((2, 2))), "enters nowhere"),
    ],
)
def test_an_objective_that_sees_nothing_warns(kw, why):
    """Reproduction: H2 on a system without z or without w was 'optimal 0.0' with no word."""
    system = slspy.LTISystem(A=A_SMALL, B2=np.eye(2), **kw)
    with pytest.warns(DegenerateProblemWarning, match=why):
        result = (SLS(horizon=4) + H2()).solve(system)
    # independent: every achievable map gives the same constant (0, or ||D11||^2 = 0 here)
    assert result.objective_value == pytest.approx(0.0, abs=1e-12)


def test_a_normal_objective_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (SLS(horizon=4) + H2()).solve(slspy.systems.chain(4))


def _pbh_uncontrollable(A, B):
    """Eigenvalues failing the PBH rank test rank [A - lambda I, B] = n (the textbook reference)."""
    n = A.shape[0]
    return [lam for lam in np.linalg.eigvals(A)
            if np.linalg.matrix_rank(np.hstack([A - lam * np.eye(n), B]), tol=1e-9) < n]


def test_an_uncontrollable_plant_is_told_to_add_actuators_not_to_relax_the_locality():
    """Reproduction: an uncontrollable plant without any locality was told to 'relax the locality'."""
    A = np.diag([1.2, 0.5, 0.3])
    B2 = np.array([[0.0], [1.0], [1.0]])
    system = slspy.LTISystem(A=A, B2=B2, B1=np.eye(3), C1=np.eye(3), D12=np.zeros((3, 1)))
    want = _pbh_uncontrollable(A, B2)
    assert [round(abs(v), 6) for v in want] == [1.2]
    got = uncontrollable_modes(A, B2)
    assert [round(abs(v), 6) for v, _ in got] == [1.2]
    with pytest.raises(InfeasibleError) as info:
        (SLS(horizon=10) + H2()).solve(system)
    message = str(info.value)
    assert "uncontrollable" in message and "1.2" in message and "actuator" in message
    assert "relax the locality" not in message
    assert "state(s) [0]" in message  # the mode lives on state 0


def test_a_nilpotent_uncontrollable_mode_is_harmless():
    """Theory: FIR synthesis needs the uncontrollable modes at 0 only (they die out by themselves)."""
    A = np.array([[0.0, 0.0], [1.0, 0.5]])
    B2 = np.array([[0.0], [1.0]])
    assert _pbh_uncontrollable(A, B2) == [0.0]
    assert uncontrollable_modes(A, B2) == []
    system = slspy.LTISystem(A=A, B2=B2, B1=np.eye(2), C1=np.eye(2), D12=np.zeros((2, 1)))
    assert (SLS(horizon=4) + H2()).solve(system).status == "optimal"


def test_an_unobservable_output_feedback_plant_is_told_to_add_sensors():
    A = np.diag([1.1, 0.5])
    system = slspy.LTISystem(A=A, B2=np.eye(2), B1=np.eye(2), C1=np.eye(2), D12=np.zeros((2, 2)),
                             C2=np.array([[0.0, 1.0]]), D21=np.zeros((1, 2)))
    with pytest.raises(InfeasibleError, match=r"unobservable.*1\.1.*sensors"):
        (SLS(horizon=8) + H2()).solve(system)


def test_too_short_a_horizon_names_the_horizon_that_works():
    """A 3-state integrator chain actuated at its end needs 3 steps (its deadbeat index)."""
    A = np.array([[0.5, 1.0, 0.0], [0.0, 0.5, 1.0], [0.0, 0.0, 0.5]])
    B2 = np.array([[0.0], [0.0], [1.0]])
    system = slspy.LTISystem(A=A, B2=B2, B1=np.eye(3), C1=np.eye(3), D12=np.zeros((3, 1)))
    assert deadbeat_index(A, B2, limit=5) == 3
    with pytest.raises(InfeasibleError, match=r"T = 2 is too short.*at least T = 3"):
        (SLS(horizon=2) + H2()).solve(system)
    # brute force: T = 3 works (the message's claim)
    assert (SLS(horizon=3) + H2()).solve(system).status == "optimal"


def _first_infeasible_column_by_brute_force(system, T, **loc):
    """Solve once per column with that column alone restricted (a SupportMask): the first that fails."""
    n = system.n_states
    px, pu = locality_patterns(system.A, system.B2, horizon=T, **loc)
    for j in range(n):
        mx = np.ones((T + 1, n, n), dtype=bool)
        mu = np.ones((T + 1, system.n_inputs, n), dtype=bool)
        for t in range(1, T + 1):
            mx[t][:, j] = px[t - 1].toarray()[:, j]
            mu[t][:, j] = pu[t - 1].toarray()[:, j]
        try:
            (SLS(horizon=T, method="direct-kkt") + H2() + SupportMask({"x": mx, "u": mu})).solve(system)
        except InfeasibleError:
            return j
    return None


@pytest.mark.parametrize("loc", [dict(d=1, comm_speed=2.0, act_delay=1.0), dict(d=2, comm_speed=1.0, act_delay=1.0)])
def test_a_too_tight_locality_names_the_first_failing_column_and_a_change_that_helps(loc):
    """Reproduction: 'the equations of some column have no solution ... or lengthen the horizon'."""
    system = slspy.systems.power_grid(4, rng=3)
    T = 6
    expected = _first_infeasible_column_by_brute_force(system, T, **loc)
    assert expected is not None
    with pytest.raises(InfeasibleError) as info:
        (SLS(horizon=T) + H2() + Locality(**loc)).solve(system)
    message = str(info.value)
    got = int(re.search(r"column (\d+) of Phi_x/Phi_u", message).group(1))
    assert got == expected
    assert re.search(r"Phi_x\[\d+\]", message) and "at node" in message
    fix = re.search(r"feasible with (\S+?)[ (]", message)
    assert fix is not None, message
    name, value = fix.group(1).split("=")
    # the suggested change really makes that column feasible (brute force, with the changed locality)
    changed = {**loc, name: float(value) if name != "d" else int(value)} if name != "horizon" else loc
    horizon = int(value) if name == "horizon" else T
    later = _first_infeasible_column_by_brute_force(system, horizon, **changed)
    assert later is None or later > got


def test_output_feedback_locality_infeasibility_is_explained():
    """The paper's chain in output feedback with d = 3, comm_speed = 2, act_delay = 1 is infeasible at T = 20."""
    chain = slspy.systems.chain(10)
    n = 10
    system = slspy.LTISystem(
        A=chain.dense("A"), B2=chain.dense("B2"), B1=np.hstack([np.eye(n), np.zeros((n, n))]),
        C1=np.vstack([np.eye(n), np.zeros((n, n))]), D12=np.vstack([np.zeros((n, n)), np.eye(n)]),
        C2=np.eye(n), D21=np.hstack([np.zeros((n, n)), np.eye(n)]),
    )
    with pytest.raises(InfeasibleError) as info:
        (SLS(horizon=20) + H2() + Locality(d=3, comm_speed=2, act_delay=1)).solve(system)
    message = str(info.value)
    assert ("column" in message or "row" in message or "together" in message), message
    assert "some column" not in message


def test_a_huge_horizon_is_refused_before_allocating_and_a_long_one_still_solves():
    """Reproduction: SLS(horizon=10**4) on 10 states ended in a SuperLU malloc failure (it now solves in the
    two-sided path; 10**6 taps do not fit)."""
    chain = slspy.systems.chain(10)
    n = 10
    of = slspy.LTISystem(
        A=chain.dense("A"), B2=chain.dense("B2"), B1=np.hstack([np.eye(n), np.zeros((n, n))]),
        C1=np.vstack([np.eye(n), np.zeros((n, n))]), D12=np.vstack([np.zeros((n, n)), np.eye(n)]),
        C2=np.eye(n), D21=np.hstack([np.zeros((n, n)), np.eye(n)]),
    )
    with pytest.raises(ResourceLimitError, match="GiB"):
        (SLS(horizon=10**6) + H2()).solve(of)
    # state feedback at a long horizon goes through the Riccati path and equals LQR (the FIR tail is negligible)
    result = (SLS(horizon=2000) + H2()).solve(chain)
    A, B2, B1 = chain.dense("A"), chain.dense("B2"), chain.dense("B1")
    C1, D12 = chain.dense("C1"), chain.dense("D12")
    P = sla.solve_discrete_are(A, B2, C1.T @ C1, D12.T @ D12)
    assert result.objective_value == pytest.approx(np.trace(B1.T @ P @ B1), rel=1e-9)


@pytest.mark.parametrize("method", ["direct", "direct-kkt", "direct-riccati", "direct-columns"])
def test_a_solver_for_a_direct_path_is_refused(method):
    """Reproduction: method='direct-kkt' with solver='SCS' was accepted and the solver silently ignored."""
    with pytest.raises(slspy.InvalidValueError, match="Drop one of them"):
        SLS(horizon=3, method=method, solver="SCS")
    SLS(horizon=3, method="cvxpy", solver="SCS")  # the cvxpy paths take it


# -- HInf on an empty map, classical algorithms, the direct-kkt memory model --------------------------------


def _achievable(A, B2, px, pu):
    """``Phi_x[1] = I``, ``Phi_x[t+1] = A Phi_x[t] + B2 Phi_u[t]`` and ``Phi_x[T+1] = 0`` (numpy)."""
    T = px.shape[0] - 1
    np.testing.assert_allclose(px[1], np.eye(A.shape[0]), atol=1e-8)
    for t in range(1, T + 1):
        nxt = px[t + 1] if t < T else np.zeros_like(px[0])
        np.testing.assert_allclose(nxt, A @ px[t] + B2 @ pu[t], atol=1e-7)


@pytest.mark.parametrize(
    "kw, why",
    [(dict(C1=np.eye(2)), "no disturbances"), (dict(B1=np.eye(2)), "no performance outputs"),
     (dict(), "no performance outputs")],
)
def test_hinf_of_an_empty_map_warns_and_is_zero_on_every_path(kw, why):
    """Reproduction: ``LTISystem(A=A, B2=I, C1=I)`` (no B1) with ``SLS(horizon=4) + HInf()`` raised ZeroDivisionError
    in hinf_fast (the certified SCS path); with no C1 either, SCS's ValueError "m must be a positive integer".

    The map from ``w`` to ``z`` is empty, so its norm is 0 for every design (the norm of a map into or from
    R^0): the plain path returns an achievable design with objective 0; the specialized paths, asked for by
    name, refuse with a typed error that says why. Every path warns first, as H2 does.
    """
    from slspy.sls import HInf

    system = slspy.LTISystem(A=A_SMALL, B2=np.eye(2), **kw)
    for method in ("auto", "cvxpy"):
        with pytest.warns(DegenerateProblemWarning, match=why):
            result = (SLS(horizon=4, method=method) + HInf()).solve(system)
        assert result.status == "optimal" and result.info["path"] == "cvxpy"
        assert result.objective_value == 0.0 and result.info["hinf_norm"] == 0.0
        _achievable(A_SMALL, np.eye(2), np.asarray(result.maps["x"]), np.asarray(result.maps["u"]))
    for method in ("hinf-modal", "hinf-primal-dual", "hinf-dual-barrier", "cvxpy-hinf-cuts", "scs-hinf-certified"):
        with pytest.warns(DegenerateProblemWarning, match=why), \
                pytest.raises(slspy.NotSupportedError, match="map from w to z is empty"):
            (SLS(horizon=4, method=method) + HInf()).solve(system)


def test_a_weighted_blind_objective_warns_too():
    """Reproduction: ``2 * HInf()`` (and ``2 * H2()``) on a system without disturbances did not warn."""
    from slspy.sls import HInf

    system = slspy.LTISystem(A=A_SMALL, B2=np.eye(2), C1=np.eye(2))
    for module in (2 * HInf(), 2 * H2()):
        with pytest.warns(DegenerateProblemWarning, match="no disturbances"):
            result = (SLS(horizon=4) + module).solve(system)
        assert result.objective_value == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    "kw, why", [(dict(C1=np.eye(2)), "no disturbances"), (dict(C1=np.eye(2), B1=np.zeros((2, 2))), "enters nowhere")]
)
def test_lqr_whose_cost_sees_nothing_warns(kw, why):
    """Reproduction: ``LQR().solve(LTISystem(A=A, B2=I, C1=I))`` (no disturbance) reported optimal 0.0 with no
    warning, while SLS + H2 on the same system warns DegenerateProblemWarning."""
    system = slspy.LTISystem(A=A_SMALL, B2=np.eye(2), **kw)
    with pytest.warns(DegenerateProblemWarning, match=why):
        result = slspy.LQR(R=np.eye(2)).solve(system)
    assert result.objective_value == 0.0  # trace(B1' P B1) with B1 empty or zero
    # the gain is still the DARE's (scipy as the reference)
    P = sla.solve_discrete_are(A_SMALL, np.eye(2), np.eye(2), np.eye(2))
    np.testing.assert_allclose(result.values["K"], -np.linalg.solve(np.eye(2) + P, P @ A_SMALL), atol=1e-12)


def test_lqg_whose_cost_sees_nothing_warns_before_its_riccati_error():
    """Reproduction: LQG on a system without disturbances gave only the filter Riccati error; it now warns first
    (the cause) and the error stays typed. All-zero weights warn the same way."""
    no_w = slspy.LTISystem(A=A_SMALL, B2=np.eye(2), C1=np.eye(2), C2=np.eye(2))
    with pytest.warns(DegenerateProblemWarning, match="no disturbances"), \
            pytest.raises(slspy.InvalidValueError, match="Riccati"):
        slspy.LQG(R=np.eye(2)).solve(no_w)
    no_z = slspy.LTISystem(A=A_SMALL, B2=np.eye(2), B1=np.eye(2))
    with pytest.warns(DegenerateProblemWarning, match="no performance outputs"), \
            pytest.raises(slspy.InvalidValueError, match="Riccati"):
        slspy.LQR().solve(no_z)


def _kkt_fill(monkeypatch, system, horizon):
    """``(nnz(L) + nnz(U) of the largest KKT factorization of a direct-kkt solve, the model's count)``."""
    import scipy.sparse.linalg as spla

    import slspy.synthesis.core.kkt as kkt
    from slspy.synthesis.core.paths import KKTPath

    seen = []
    real = spla.splu

    def spy(K, *args, **kwargs):
        lu = real(K, *args, **kwargs)
        seen.append((K.shape[0], lu.L.nnz + lu.U.nnz))
        return lu

    monkeypatch.setattr(kkt.spla, "splu", spy)
    alg = SLS(horizon=horizon, method="direct-kkt") + H2()
    alg.solve(system)
    problem = alg.make_problem(system)
    shape = alg.kkt_structure(problem)
    n = problem.n_variables_estimate
    model = KKTPath.fill_nonzeros(n, alg.cost_profile(problem), horizon=horizon, rows=n * (1 + shape["rows"]),
                                  blocks=shape["blocks"], density=shape["density"])
    monkeypatch.undo()
    return max(seen)[1], model


def test_the_direct_kkt_memory_model_counts_the_lu_fill(monkeypatch):
    """Reproduction: ``SLS(horizon=10**5, method='direct-kkt')`` on ``chain(10)`` was estimated at 12.5 GB (the
    setup only) with 22.6 GiB available, so it ran; SuperLU printed "Not enough memory" and a plain MemoryError
    came after 45 s. The model now counts SuperLU's fill: checked here against the real ``nnz(L) + nnz(U)``
    (measured on plants the model was not fitted to as well: a 2-D grid, a dense random plant)."""
    rng = np.random.default_rng(3)
    dense = rng.standard_normal((6, 6))
    dense *= 0.9 / max(abs(np.linalg.eigvals(dense)))
    eye, zero = np.eye(4), np.zeros((4, 4))
    of = slspy.LTISystem(A=slspy.systems.chain(4).dense("A"), B2=eye, B1=np.hstack([eye, zero]),
                         C1=np.vstack([eye, zero]), D12=np.vstack([zero, eye]), C2=eye, D21=np.hstack([zero, eye]))
    cases = [(slspy.systems.chain(10), 50), (slspy.systems.chain(10), 200), (slspy.systems.grid_2d(3, 3), 60),
             (_plant(dense, np.eye(6)), 60), (of, 20)]
    for system, horizon in cases:
        real, model = _kkt_fill(monkeypatch, system, horizon)
        assert real <= model <= 2.0 * real, (system, horizon, real, model)


def test_the_reported_horizon_is_refused_quickly_naming_one_that_fits():
    """The reproduction's case on a machine with 22.6 GiB: refused before anything is built, with a horizon."""
    import time

    start = time.perf_counter()
    with pytest.raises(ResourceLimitError, match=r"longest horizon that fits this path is about \d+") as info:
        (SLS(horizon=10**5, method="direct-kkt", memory_limit=22.6 * 2**30) + H2()).solve(slspy.systems.chain(10))
    assert time.perf_counter() - start < 5.0
    fits = int(re.search(r"fits this path is about (\d+)", str(info.value)).group(1))
    assert 10**4 < fits < 10**5
    assert "method='direct-kkt' was requested" not in str(info.value)  # only the path asked for


def test_an_allocation_failure_in_the_factorization_is_a_resource_limit_error(monkeypatch, capfd):
    """Reproduction (the failure itself): SuperLU's MemoryError left the KKT solve untyped. It is now a
    ResourceLimitError (also a MemoryError) naming the horizon and one that the model says fits; nothing printed."""
    import slspy.synthesis.core.kkt as kkt

    def out_of_memory(*args, **kwargs):
        raise MemoryError()

    monkeypatch.setattr(kkt.spla, "splu", out_of_memory)
    with pytest.raises(ResourceLimitError, match=r"horizon 200 ran out of memory.*longest horizon that fits") as info:
        (SLS(horizon=200, method="direct-kkt", memory_limit=2**30) + H2()).solve(slspy.systems.chain(10))
    assert isinstance(info.value, MemoryError)
    fits = int(re.search(r"fits this path is about (\d+)", str(info.value)).group(1))
    assert 1 <= fits < 200
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == ""


@pytest.mark.parametrize("method", ["auto", "cvxpy", "direct-kkt", "direct-columns"])
def test_weights_that_add_a_disturbance_to_a_plant_without_one(method):
    """A plant without w warns that H2 sees nothing and suggests weights; ``H2(B1=I)`` then raised
    DimensionError (the plant's empty D11 did not fit). Now it equals H2 on the same plant built with B1 = I."""
    from slspy.sls import HInf

    A = np.array([[0.5, 0.1], [0.1, 0.5]])
    C1, D12 = np.vstack([np.eye(2), np.zeros((2, 2))]), np.vstack([np.zeros((2, 2)), np.eye(2)])
    bare = slspy.LTISystem(A=A, B2=np.eye(2), C1=C1, D12=D12)
    full = slspy.LTISystem(A=A, B1=np.eye(2), B2=np.eye(2), C1=C1, D12=D12)
    want = (SLS(horizon=3, method="direct-kkt") + H2()).solve(full)
    got = (SLS(horizon=3, method=method) + H2(B1=np.eye(2))).solve(bare)
    assert got.objective_value == pytest.approx(want.objective_value, rel=1e-7)
    np.testing.assert_allclose(got.maps["u"], want.maps["u"], atol=1e-7)
    if method == "auto":
        h = (SLS(horizon=3) + HInf(B1=np.eye(2))).solve(bare)
        assert h.objective_value == pytest.approx((SLS(horizon=3) + HInf()).solve(full).objective_value, rel=1e-7)
    with pytest.raises(DimensionError, match="D11"):  # a D11 weight of the wrong shape is still refused
        (SLS(horizon=3, method=method) + H2(B1=np.eye(2), D11=np.zeros((4, 3)))).solve(bare)
