"""SLS synthesis against independent references (DARE, LQG, simulation)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from sls_helpers import impulse_responses, lqg_cost, lqr_cost, output_feedback_chain, paper_chain

import slspy
from slspy.analysis import closed_loop, h2_norm, spectral_radius
from slspy.sls import H2, SLS, Custom, Locality, Scale, SupportMask

METHODS = ["cvxpy", "direct"]


@pytest.mark.parametrize("method", METHODS)
def test_state_feedback_h2_converges_to_lqr(method):
    system = paper_chain()
    ref = lqr_cost(system)
    values = [(SLS(horizon=T, method=method) + H2()).solve(system).objective_value for T in (3, 6, 10, 20)]
    assert all(a >= b - 1e-9 for a, b in zip(values, values[1:]))  # more taps never hurt
    assert values[0] > ref * (1 + 1e-6)  # a short horizon is strictly worse
    assert values[-1] == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_output_feedback_h2_is_lqg(method):
    system = output_feedback_chain(sigma=1.0)
    ref = lqg_cost(system)
    short = (SLS(horizon=4, method=method) + H2()).solve(system).objective_value
    result = (SLS(horizon=20, method=method) + H2()).solve(system)
    assert short > ref * (1 + 1e-6)
    assert result.objective_value == pytest.approx(ref, rel=1e-6)
    assert result.status == "optimal"


def test_output_feedback_without_measurement_noise_is_lqr():
    system = output_feedback_chain(sigma=0.0)
    value = (SLS(horizon=20) + H2()).solve(system).objective_value
    assert value == pytest.approx(lqr_cost(paper_chain()), rel=1e-6)


def _check_state_feedback_realization(system, result, horizon):
    x, u = impulse_responses(system, result.controller, horizon=horizon)
    phi_x, phi_u = result.phi_x, result.phi_u
    T = phi_x.shape[0] - 1
    # x[t] = Phi_x[t] e_j: pad the designed maps with zeros beyond T.
    want_x = np.zeros((horizon, system.n_states, system.n_states))
    want_u = np.zeros((horizon, system.n_inputs, system.n_states))
    want_x[: T + 1], want_u[: T + 1] = phi_x, phi_u
    np.testing.assert_allclose(x, np.transpose(want_x, (0, 2, 1)), atol=1e-8)
    np.testing.assert_allclose(u, np.transpose(want_u, (0, 2, 1)), atol=1e-8)


@pytest.mark.parametrize("locality", [None, Locality(d=3, comm_speed=2, act_delay=1)])
def test_state_feedback_controller_realizes_the_maps(locality):
    system = paper_chain()
    alg = SLS(horizon=15) + H2()
    if locality is not None:
        alg += locality
    result = alg.solve(system)
    _check_state_feedback_realization(system, result, horizon=25)


@pytest.mark.parametrize("D22", [None, "random"])
def test_output_feedback_controller_realizes_the_maps(D22):
    n = 6
    if D22 == "random":
        D22 = 0.3 * np.random.default_rng(3).standard_normal((n, n))
    design_plant = output_feedback_chain(n, sigma=0.5)
    plant = output_feedback_chain(n, sigma=0.5, D22=D22)
    result = (SLS(horizon=12) + H2()).solve(plant)
    x, u = impulse_responses(plant, result.controller, horizon=20)
    T = 12
    maps = {k: np.zeros((20, *v.shape[1:])) for k, v in result.maps.items()}
    for k, v in result.maps.items():
        maps[k][: T + 1] = v
    # Process-noise impulses (first n disturbances): x = Phi_xx e_j, u = Phi_ux e_j.
    np.testing.assert_allclose(x[:, :n], np.transpose(maps["xx"], (0, 2, 1)), atol=1e-8)
    np.testing.assert_allclose(u[:, :n], np.transpose(maps["ux"], (0, 2, 1)), atol=1e-8)
    # Measurement-noise impulses: delta_y = 0.5 e_j, x = 0.5 Phi_xy e_j, u = 0.5 Phi_uy e_j.
    np.testing.assert_allclose(x[:, n:], 0.5 * np.transpose(maps["xy"], (0, 2, 1)), atol=1e-8)
    np.testing.assert_allclose(u[:, n:], 0.5 * np.transpose(maps["uy"], (0, 2, 1)), atol=1e-8)
    assert design_plant.n_states == n


def test_phi_conventions_and_fir_closure():
    system = output_feedback_chain(5)
    r = (SLS(horizon=8) + H2()).solve(system)
    A, B2, C2 = system.A, system.B2, system.C2
    for name in ("xx", "ux", "xy"):
        assert not np.any(r.maps[name][0])
    np.testing.assert_allclose(r.phi_xx[1], np.eye(5), atol=1e-10)
    np.testing.assert_allclose(A @ r.phi_xx[8] + B2 @ r.phi_ux[8], 0, atol=1e-9)
    np.testing.assert_allclose(r.phi_xx[8] @ A + r.phi_xy[8] @ C2, 0, atol=1e-9)
    np.testing.assert_allclose(r.phi_ux[1], r.phi_uy[0] @ C2, atol=1e-9)
    sf = (SLS(horizon=8) + H2()).solve(paper_chain(5))
    assert sf.phi_x.shape == (9, 5, 5) and sf.phi_u.shape == (9, 5, 5)
    np.testing.assert_allclose(system.A @ sf.phi_x[8] + sf.phi_u[8], 0, atol=1e-9)


@pytest.mark.parametrize("kind", ["state", "output"])
def test_to_statespace_matches_time_domain_controller(kind):
    system = paper_chain(6) if kind == "state" else output_feedback_chain(6, D22=0.1 * np.eye(6))
    result = (SLS(horizon=10) + H2()).solve(system)
    ss = result.controller.to_statespace()
    noise = slspy.noise.GaussianNoise(system.n_disturbances, rng=7)
    a = slspy.Simulator(system=system, controller=result.controller, noise=noise, horizon=40).run()
    b = slspy.Simulator(system=system, controller=ss, noise=noise, horizon=40).run()
    np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    np.testing.assert_allclose(a.x, b.x, atol=1e-9)
    # The realized loop's H2 norm (Lyapunov) equals the designed objective.
    Ac, Bc, Cc, Dc = closed_loop(system, result.controller)
    assert spectral_radius(Ac) < 1
    assert h2_norm(Ac, Bc, Cc, Dc) ** 2 == pytest.approx(result.objective_value, rel=1e-7)


def _brute_force_patterns(A, B2, T, d, comm_speed, act_delay):
    """The locality convention written independently with dense integer matrix powers."""
    C = (np.abs(A) > 0).astype(int)
    L = np.linalg.matrix_power(C, d - 1) > 0
    info = np.eye(len(A), dtype=int)
    counter = -comm_speed * act_delay
    out = []
    for _ in range(T):
        counter += comm_speed
        while counter >= 1:
            info = ((C @ info) > 0).astype(int)
            counter -= 1
        px = (info > 0) & L
        pu = (np.abs(B2).T.astype(int) @ px.astype(int)) > 0
        out.append((px, pu))
    return out


@pytest.mark.parametrize("d,speed,delay", [(3, 2, 1), (2, 1, 0), (4, 1.5, 1), (5, 3, 0)])
@pytest.mark.parametrize("method", METHODS)
def test_locality_support_and_cost(d, speed, delay, method):
    system = paper_chain()
    T = 12
    central = (SLS(horizon=T, method=method) + H2()).solve(system).objective_value
    result = (SLS(horizon=T, method=method) + H2() + Locality(d=d, comm_speed=speed, act_delay=delay)).solve(system)
    for tau, (px, pu) in enumerate(_brute_force_patterns(system.A, system.B2, T, d, speed, delay), start=1):
        assert not np.any(result.phi_x[tau][~px]), f"Phi_x[{tau}] leaves its support"
        assert not np.any(result.phi_u[tau][~pu]), f"Phi_u[{tau}] leaves its support"
    assert result.objective_value >= central * (1 - 1e-9)
    _check_state_feedback_realization(system, result, horizon=T + 5)


@pytest.mark.parametrize("method", METHODS)
def test_infeasible_locality_raises(method):
    system = paper_chain()
    alg = SLS(horizon=10, method=method) + H2() + Locality(d=1, comm_speed=0.5, act_delay=3)
    with pytest.raises(slspy.InfeasibleError, match="infeasible|no solution"):
        alg.solve(system)


def test_support_mask_forbidding_the_diagonal_is_infeasible():
    system = paper_chain(4)
    mask = ~np.eye(4, dtype=bool)
    with pytest.raises(slspy.InfeasibleError):
        (SLS(horizon=5) + H2() + SupportMask({"x": mask})).solve(system)


def test_objective_composition_order():
    system = paper_chain(5)
    h2 = (SLS(horizon=8) + H2()).solve(system).objective_value
    for method in METHODS:
        assert (SLS(horizon=8, method=method) + H2() + Scale(3.0)).solve(system).objective_value == pytest.approx(
            3 * h2, rel=1e-7
        )
        # Scale first multiplies the empty objective: H2 alone remains.
        assert (SLS(horizon=8, method=method) + Scale(3.0) + H2()).solve(system).objective_value == pytest.approx(
            h2, rel=1e-7
        )
        assert (SLS(horizon=8, method=method) + 2 * H2()).solve(system).objective_value == pytest.approx(
            2 * h2, rel=1e-7
        )


def test_custom_objective_equals_h2_written_by_hand():
    import cvxpy as cp

    system = paper_chain(5)

    def frobenius(phi, h):
        terms = [cp.sum_squares(phi.coefficient("x", t)) + cp.sum_squares(phi.coefficient("u", t)) for t in range(9)]
        return cp.sum(cp.hstack(terms)) + h

    custom = (SLS(horizon=8) + Custom(frobenius)).solve(system)
    ref = (SLS(horizon=8) + H2()).solve(system)
    assert custom.solver == "CLARABEL" and ref.solver in ("direct-riccati", "direct-kkt")
    assert custom.objective_value == pytest.approx(ref.objective_value, rel=1e-6)
    np.testing.assert_allclose(custom.phi_u, ref.phi_u, atol=1e-6)


def test_feasibility_only_problem():
    system = paper_chain(5)
    r = (SLS(horizon=6) + Locality(d=3, comm_speed=2, act_delay=0)).solve(system)
    assert r.objective_value == 0.0
    A = system.A
    res = [r.phi_x[t + 1] - A @ r.phi_x[t] - r.phi_u[t] for t in range(1, 6)]
    np.testing.assert_allclose(res, 0, atol=1e-8)
    np.testing.assert_allclose(A @ r.phi_x[6] + r.phi_u[6], 0, atol=1e-8)


def test_objective_without_output_feedback_support_is_rejected():
    import cvxpy as cp

    alg = SLS(horizon=5) + Custom(lambda phi, h: cp.sum_squares(phi.coefficient("x", 1)) + h, output_feedback=False)
    with pytest.raises(slspy.NotSupportedError, match="output-feedback"):
        alg.solve(output_feedback_chain(4))


def test_sparse_system_gives_the_same_design():
    dense = paper_chain(8)
    sparse_sys = slspy.systems.chain(8, sparse=True)
    assert sp.issparse(sparse_sys.A)
    a = (SLS(horizon=10) + H2() + Locality(d=3, comm_speed=2, act_delay=1)).solve(dense)
    b = (SLS(horizon=10) + H2() + Locality(d=3, comm_speed=2, act_delay=1)).solve(sparse_sys)
    assert a.objective_value == pytest.approx(b.objective_value, rel=1e-10)


def test_solver_limit_is_an_error_not_a_result():
    import cvxpy as cp

    system = paper_chain(5)
    l1 = Custom(lambda phi, h: cp.norm1(phi.variable) + h)
    alg = SLS(horizon=8, solver="SCS", solver_options={"max_iters": 2}) + H2() + l1
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = alg.solve(system)
        except slspy.SolverError as exc:
            assert "status" in str(exc)
        else:  # an inaccurate answer must be labelled and warned about, never passed as optimal
            assert result.status == "optimal_inaccurate"
            assert any(issubclass(w.category, slspy.InaccurateSolutionWarning) for w in caught)


def test_bad_arguments():
    with pytest.raises(slspy.InvalidValueError, match="horizon"):
        SLS(horizon=0)
    with pytest.raises(slspy.InvalidValueError, match="not installed"):
        SLS(horizon=3, solver="NO_SUCH_SOLVER")
    with pytest.raises(slspy.InvalidValueError, match="method"):
        SLS(horizon=3, method="magic")
    alg = SLS(horizon=3)
    with pytest.raises(TypeError):
        alg += 3
    with pytest.raises(TypeError):
        _ = alg + "H2"
    with pytest.raises(TypeError):
        _ = "x" * H2()
    with pytest.raises(slspy.InvalidValueError, match="SLSObjective"):
        alg.add(object())
    with pytest.raises(slspy.InvalidValueError, match="SystemModel"):
        alg.solve("not a system")
    with pytest.raises(slspy.InvalidValueError, match="d must be"):
        Locality(d=0)
    with pytest.raises(slspy.NotSupportedError, match="direct"):
        import cvxpy as cp

        (SLS(horizon=3, method="direct") + Custom(lambda phi, h: cp.norm1(phi.variable))).solve(paper_chain(3))


def test_bad_masks_concave_objectives_iop_modules_and_solver_settings_are_typed():
    import cvxpy as cp

    system = paper_chain(3)
    with pytest.raises(slspy.DimensionError, match="Phi_x"):
        (SLS(horizon=4) + H2() + SupportMask({"x": np.ones((2, 2), bool)})).solve(system)
    with pytest.raises(slspy.InvalidValueError, match="Phi_xx"):
        (SLS(horizon=4) + H2() + SupportMask({"xx": np.ones((3, 3), bool)})).solve(system)
    with pytest.raises(slspy.InvalidValueError, match="convex"):
        (SLS(horizon=4, method="cvxpy") + Custom(lambda phi, h: -cp.sum_squares(phi.variable) + h)).solve(system)
    with pytest.raises(slspy.NotSupportedError, match="IOP module"):
        (SLS(horizon=4) + slspy.iop.H2()).solve(system)
    with pytest.raises(slspy.InvalidValueError, match="cvxpy path"):
        SLS(horizon=4, method="direct", solver="SCS")


def test_sparse_fir_map_indexes_like_the_dense_array():
    from slspy.controllers.sls import SparseFIRMap

    dense = np.random.default_rng(0).standard_normal((4, 3, 5))
    fir = SparseFIRMap([sp.csr_array(t) for t in dense])
    assert fir.shape == dense.shape and fir.ndim == 3
    assert fir[2, 1, 4] == dense[2, 1, 4]
    np.testing.assert_array_equal(fir[3, 0], dense[3, 0])
    np.testing.assert_array_equal(fir[1].toarray(), dense[1])
    np.testing.assert_array_equal(np.asarray(fir), dense)


def test_badly_scaled_infeasible_problem_is_infeasible_on_every_path():
    base = paper_chain(8)
    tiny = base.with_matrices(A=base.A * 1e-8)  # d = 1 cannot cancel the (tiny) coupling
    for kwargs in ({"method": "direct", "decomposition": False}, {"method": "cvxpy"}, {}):
        with pytest.raises(slspy.InfeasibleError):
            (SLS(horizon=10, **kwargs) + H2() + Locality(d=1)).solve(tiny)


def test_ill_conditioned_but_feasible_problem_agrees_across_paths():
    # Independent reference: numpy's SVD least squares says E v = e is consistent here.
    system = output_feedback_chain(4, sigma=0.5, D22=0.3 * np.ones((4, 4)))
    mask = SupportMask({"uy": np.eye(4, dtype=bool)})
    direct = (SLS(horizon=10, method="direct") + H2() + mask).solve(system)
    conic = (SLS(horizon=10, method="cvxpy") + H2() + mask).solve(system)
    assert direct.objective_value == pytest.approx(conic.objective_value, rel=1e-5)
    A, B2, C2 = system.A, system.B2, system.C2
    res = [direct.phi_xx[t + 1] - direct.phi_xx[t] @ A - direct.phi_xy[t] @ C2 for t in range(1, 10)]
    np.testing.assert_allclose(res, 0, atol=1e-9)
    res = [direct.phi_xx[t + 1] - A @ direct.phi_xx[t] - B2 @ direct.phi_ux[t] for t in range(1, 10)]
    np.testing.assert_allclose(res, 0, atol=1e-9)


def test_lqg_controller_simulated_equals_the_sls_optimal_maps():
    # The H2-optimal closed loop is unique, so the LQG controller (Riccati + Kalman) simulated
    # under impulses must reproduce the SLS-optimal FIR maps (computed by a different method).
    system = output_feedback_chain(6, sigma=0.7)
    result = (SLS(horizon=25) + H2()).solve(system)
    x, u = impulse_responses(system, slspy.LQG().synthesize(system), horizon=26)
    n = 6
    np.testing.assert_allclose(x[:, :n], np.transpose(result.phi_xx, (0, 2, 1)), atol=1e-7)
    np.testing.assert_allclose(u[:, :n], np.transpose(result.phi_ux, (0, 2, 1)), atol=1e-7)
    np.testing.assert_allclose(x[:, n:], 0.7 * np.transpose(result.phi_xy, (0, 2, 1)), atol=1e-7)
    np.testing.assert_allclose(u[:, n:], 0.7 * np.transpose(result.phi_uy, (0, 2, 1)), atol=1e-7)
