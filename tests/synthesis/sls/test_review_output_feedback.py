"""A new user's review of output-feedback SLS, IOP and LQG: answers, realizations, bad input, estimates.

Every numerical check is against a reference written here: the LQG cost from scipy's two DAREs and a
Lyapunov equation (with correlated weights and noises, ``D11`` and ``D22``), a brute-force simulation of
the plant equations, a plain cvxpy formulation of localized output-feedback SLS, and the Markov
parameters of python-control's closed loop.

Defects found (each test's docstring holds the reproduction):

- ``LQG`` / ``LQR`` took weights and covariances that are not positive semidefinite and returned a
  meaningless "optimum" (a negative H2 cost, a negative "covariance" Sigma), and blamed a non-symmetric
  weight on stabilizability (:func:`test_lqg_refuses_weights_that_are_not_positive_semidefinite`,
  :func:`test_a_non_symmetric_weight_is_named`);
- ``LQG(W=..., V=..., S=...)`` reported a cost with the plant's ``B1`` instead of ``W``, and its controller
  used ``B1 D21'`` instead of the given ``S`` (:func:`test_lqg_noise_overrides_design_for_the_given_covariances`);
- ``direct-twosided`` estimated its time about 300 times too low on long horizons
  (:func:`test_two_sided_time_estimate_is_honest`) and its memory 25 % too low on small plants
  (:func:`test_two_sided_memory_estimate_covers_its_measured_peak`);
- a horizon of 10^9 took minutes before the ``ResourceLimitError`` (a Python loop over the taps in the
  variable count), and with ``Locality`` it was never refused (:func:`test_huge_requests_are_refused_at_once`);
- IOP at a horizon of 10^9 built a 4 GB dense mask before refusing, and at 10^10 raised ``SolverError``
  (a wrapped ``MemoryError``) (:func:`test_iop_huge_horizons_are_refused_before_the_mask_is_built`);
- weights near the float range leaked numpy's overflow or ``LinAlgError``
  (:func:`test_weights_near_the_float_range_give_a_typed_error`);
- ``SLSOutputFeedbackController(D22=...)`` took a NaN ``D22`` silently and raised untyped numpy errors for
  a string or a ragged list (:func:`test_output_feedback_controller_checks_d22`); a map of the wrong length
  was blamed on another map (:func:`test_output_feedback_controller_names_every_shape`);
- the SLS and IOP controllers' ``output(y)`` / ``update(y, u)`` raised numpy errors for a string or a
  vector of the wrong length, and turned ``None`` into NaN controls
  (:func:`test_controller_steps_check_the_measurement`);
- a controller file with a bad argument value was reported as "wrong arguments" (an ``InvalidTypeError`` is
  also a ``TypeError``) (:func:`test_a_controller_record_with_a_bad_value_is_named_a_bad_value`);
- an IOP mask that empties an equation was explained in SLS's terms, ``Phi_x[1] = I``
  (:func:`test_iop_mask_that_empties_an_equation_names_the_iop_maps`);
- ``solver=`` / ``solver_options=`` were silently unused when a direct path answered, and a named direct
  path took ``solver_options`` (:func:`test_solver_settings_are_never_silently_unused`);
- IOP's H2 on a plant whose ``P_zu`` or ``P_yw`` is empty or zero gave ``optimal`` without a warning, and
  its cvxpy path a misleading solver error (:func:`test_a_blind_iop_objective_warns_and_solves_on_every_path`).
"""

from __future__ import annotations

import os
import time
import tracemalloc
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp
from sls_helpers import conv, random_plant

import slspy
import slspy.iop
from slspy.controllers.iop import IOPController
from slspy.controllers.sls import SLSOutputFeedbackController
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, NotSupportedError
from slspy.sls import H2, SLS, Locality


@pytest.fixture(autouse=True)
def nothing_printed(capsys):
    yield
    out, err = capsys.readouterr()
    assert out == "" and err == "", f"the library printed: {out!r} {err!r}"


# -- references written here ---------------------------------------------------------------------------


def lqg_reference(system: slspy.LTISystem) -> float:
    """``||T_zw||_2^2`` of the current-measurement LQG loop, general weights and noises.

    Control DARE with cross term ``N = C1'D12``; full-information feed-forward ``F0`` on ``w``; predictor DARE
    with ``W = B1B1'``, ``V = D21D21'``, ``S = B1D21'``; the filter ``x[t|t] = x[t|t-1] + Lx e``,
    ``w[t|t] = Lw e`` with ``e = y - D22 u - C2 x[t|t-1]``; ``u = F x[t|t] + F0 w[t|t]``. The closed loop in
    the state ``[x; x[t|t-1]]`` (``D22`` cancels in ``e``) and its Gramian from a Lyapunov equation.
    """
    d = system.dense
    A, B1, B2, C1, D11, D12, C2, D21 = (d(k) for k in ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21"))
    Q, R, N = C1.T @ C1, D12.T @ D12, C1.T @ D12
    P = la.solve_discrete_are(A, B2, Q, R, s=N)
    RP = R + B2.T @ P @ B2
    F = -np.linalg.solve(RP, B2.T @ P @ A + N.T)
    F0 = -np.linalg.solve(RP, B2.T @ P @ B1 + D12.T @ D11)
    Sigma = la.solve_discrete_are(A.T, C2.T, B1 @ B1.T, D21 @ D21.T, s=B1 @ D21.T)
    Minv = np.linalg.inv(C2 @ Sigma @ C2.T + D21 @ D21.T)
    Lx, Lw = Sigma @ C2.T @ Minv, D21.T @ Minv
    G = F @ Lx + F0 @ Lw  # u = F x_pred + G e
    J = A @ Lx + B1 @ Lw  # x_pred+ = A x_pred + B2 u + J e
    Ac = np.block([[A + B2 @ G @ C2, B2 @ (F - G @ C2)], [J @ C2 + B2 @ G @ C2, A - J @ C2 + B2 @ (F - G @ C2)]])
    Bc = np.vstack([B1 + B2 @ G @ D21, J @ D21 + B2 @ G @ D21])
    Cc = np.hstack([C1 + D12 @ G @ C2, D12 @ (F - G @ C2)])
    Dc = D11 + D12 @ G @ D21
    Wc = la.solve_discrete_lyapunov(Ac, Bc @ Bc.T)
    return float(np.trace(Cc @ Wc @ Cc.T) + np.sum(Dc**2))


def brute_force_impulses(system: slspy.LTISystem, controller, horizon: int):
    """``x[t]``, ``u[t]``, ``y[t]`` for ``w[0] = e_j`` (every ``j``), by the plant equations written out here.

    The loop ``u = K0 y + r``, ``y = C2 x + D21 w + D22 u`` is solved at each step with the controller's
    feed-through ``K0``; returns arrays ``(horizon, dim, n_w)``.
    """
    d = system.dense
    A, B1, B2, C2, D21, D22 = (d(k) for k in ("A", "B1", "B2", "C2", "D21", "D22"))
    n, n_w = B1.shape
    m, p = B2.shape[1], C2.shape[0]
    X, U, Y = np.zeros((horizon, n, n_w)), np.zeros((horizon, m, n_w)), np.zeros((horizon, p, n_w))
    for j in range(n_w):
        controller.reset()
        x = np.zeros(n)
        for t in range(horizon):
            w = np.zeros(n_w)
            w[j] = 1.0 if t == 0 else 0.0
            K0 = controller.feedthrough
            y_open = C2 @ x + D21 @ w
            rest = controller.output(y_open) - K0 @ y_open
            u = np.linalg.solve(np.eye(m) - K0 @ D22, K0 @ y_open + rest)
            y = y_open + D22 @ u
            controller.update(y, u)
            X[t, :, j], U[t, :, j], Y[t, :, j] = x, u, y
            x = A @ x + B1 @ w + B2 @ u
    return X, U, Y


def padded(a, taps: int) -> np.ndarray:
    a = np.asarray(a.toarray() if hasattr(a, "toarray") else a)
    out = np.zeros((taps, *a.shape[1:]))
    k = min(taps, a.shape[0])
    out[:k] = a[:k]
    return out


def designed_impulses(system: slspy.LTISystem, maps, horizon: int):
    """``x = Phi_xx B1 + Phi_xy D21``, ``u = Phi_ux B1 + Phi_uy D21`` (coefficient ``t`` at time ``t``)."""
    d = system.dense
    B1, D21 = d("B1"), d("D21")
    x = padded(maps["xx"], horizon) @ B1 + padded(maps["xy"], horizon) @ D21
    u = padded(maps["ux"], horizon) @ B1 + padded(maps["uy"], horizon) @ D21
    return x, u


def markov(A, B, C, D, taps: int) -> np.ndarray:
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    out, power = [D], np.eye(A.shape[0])
    for _ in range(1, taps):
        out.append(C @ power @ B)
        power = A @ power
    return np.array(out)


def cvxpy_output_feedback_h2(system: slspy.LTISystem, horizon: int, masks: dict[str, np.ndarray]):
    """Output-feedback H2 SLS written directly in cvxpy: both achievability equations, support masks.

    ``Phi_xx[t+1] = A Phi_xx[t] + B2 Phi_ux[t] = Phi_xx[t] A + Phi_xy[t] C2`` (plus ``I`` at ``t = 0``), and
    likewise for the other maps; ``Phi_xx[0] = Phi_ux[0] = Phi_xy[0] = 0``, every map zero beyond ``T``;
    objective ``sum_t ||[C1 D12] Phi[t] [B1; D21] + D11 delta_t||_F^2``.
    """
    import cvxpy as cp

    d = system.dense
    A, B1, B2, C1, D11, D12, C2, D21 = (d(k) for k in ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21"))
    n, m, p, T = A.shape[0], B2.shape[1], C2.shape[0], horizon
    shapes = {"xx": (n, n), "ux": (m, n), "xy": (n, p), "uy": (m, p)}
    phi = {k: [cp.Variable(s) for _ in range(T + 2)] for k, s in shapes.items()}
    cons = [phi[k][T + 1] == 0 for k in shapes]
    cons += [phi[k][0] == 0 for k in ("xx", "ux", "xy")]
    for k, mask in masks.items():
        for t in range(T + 1):
            off = ~mask[t]
            if off.any():
                cons.append(cp.multiply(off.astype(float), phi[k][t]) == 0)
    xx, ux, xy, uy = (phi[k] for k in ("xx", "ux", "xy", "uy"))
    for t in range(T + 1):
        eye = np.eye(n) if t == 0 else np.zeros((n, n))
        cons += [xx[t + 1] == A @ xx[t] + B2 @ ux[t] + eye, xy[t + 1] == A @ xy[t] + B2 @ uy[t],
                 xx[t + 1] == xx[t] @ A + xy[t] @ C2 + eye, ux[t + 1] == ux[t] @ A + uy[t] @ C2]
    cost = 0
    for t in range(T + 1):
        z = C1 @ (xx[t] @ B1 + xy[t] @ D21) + D12 @ (ux[t] @ B1 + uy[t] @ D21) + (D11 if t == 0 else 0)
        cost = cost + cp.sum_squares(z)
    problem = cp.Problem(cp.Minimize(cost), cons)
    problem.solve(solver="CLARABEL")
    return problem.value, {k: np.array([v.value for v in phi[k][: T + 1]]) for k in shapes}


# -- output-feedback H2 SLS equals LQG ---------------------------------------------------------------------

LQG_CASES = {
    "uncorrelated, partial sensing": dict(n=4, m=2, p=3, rho=0.9, seed=1),
    "correlated weights and noises": dict(n=4, m=2, p=3, rho=0.9, seed=1, correlated=True),
    "unstable, D11 and D22": dict(n=5, m=2, p=2, rho=1.1, seed=2, correlated=True, D22=True, D11=True),
    "SISO": dict(n=3, m=1, p=1, rho=0.5, seed=3),
    "wide B2 (5 inputs, 1 sensor)": dict(n=3, m=5, p=1, rho=0.8, seed=4, D22=True),
    "tall C2 (1 input, 6 sensors)": dict(n=3, m=1, p=6, rho=0.8, seed=5, D22=True),
    "square, unstable, correlated": dict(n=6, m=6, p=6, rho=1.3, seed=6, correlated=True),
}


@pytest.mark.parametrize("name", list(LQG_CASES))
def test_long_horizon_output_feedback_h2_equals_the_lqg_cost(name):
    """``SLS(horizon=60) + H2()`` and ``slspy.LQG()`` against the two-DARE reference, to 1e-10."""
    system = random_plant(**LQG_CASES[name])
    reference = lqg_reference(system)
    assert slspy.LQG().solve(system).objective_value == pytest.approx(reference, rel=1e-11)
    result = (SLS(horizon=60) + H2()).solve(system)
    assert result.info["path"] == "direct-twosided"
    assert result.objective_value == pytest.approx(reference, rel=1e-10)


@pytest.mark.parametrize("name", ["uncorrelated, partial sensing", "unstable, D11 and D22",
                                  "tall C2 (1 input, 6 sensors)"])
def test_lqg_controller_closes_the_loop_to_its_reported_cost(name):
    """The LQG controller's loop, built here from its (A, B, C, D) and the plant, has the reported H2 cost."""
    system = random_plant(**LQG_CASES[name])
    result = slspy.LQG().solve(system)
    K = result.controller
    d = system.dense
    A, B1, B2, C1, D11, D12, C2, D21, D22 = (d(k) for k in ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21", "D22"))
    m = B2.shape[1]
    H = np.linalg.inv(np.eye(m) - K.D @ D22)  # u = H (D (C2 x + D21 w) + C xi)
    Ac = np.block([[A + B2 @ H @ K.D @ C2, B2 @ H @ K.C],
                   [K.B @ (C2 + D22 @ H @ K.D @ C2), K.A + K.B @ D22 @ H @ K.C]])
    Bc = np.vstack([B1 + B2 @ H @ K.D @ D21, K.B @ (D21 + D22 @ H @ K.D @ D21)])
    Cc = np.hstack([C1 + D12 @ H @ K.D @ C2, D12 @ H @ K.C])
    Dc = D11 + D12 @ H @ K.D @ D21
    assert max(abs(np.linalg.eigvals(Ac))) < 1
    W = la.solve_discrete_lyapunov(Ac, Bc @ Bc.T)
    cost = float(np.trace(Cc @ W @ Cc.T) + np.sum(Dc**2))
    assert result.objective_value == pytest.approx(cost, rel=1e-10)
    assert cost == pytest.approx(lqg_reference(system), rel=1e-10)


@pytest.mark.parametrize("name", ["correlated weights and noises", "unstable, D11 and D22",
                                  "wide B2 (5 inputs, 1 sensor)", "tall C2 (1 input, 6 sensors)"])
@pytest.mark.parametrize("method", ["auto", "direct-kkt", "cvxpy"])
def test_every_path_realizes_its_maps_by_brute_force(name, method):
    """General ``B1``, ``D21`` (not ``[I 0]``) and ``D22``: the simulated impulse responses are the maps."""
    system = random_plant(**LQG_CASES[name])
    horizon = 8
    result = (SLS(horizon=horizon, method=method) + H2()).solve(system)
    x, u, _ = brute_force_impulses(system, result.controller, horizon + 6)
    want_x, want_u = designed_impulses(system, result.maps, horizon + 6)
    scale = max(1.0, np.abs(want_x).max(), np.abs(want_u).max())
    np.testing.assert_allclose(x, want_x, atol=1e-10 * scale)
    np.testing.assert_allclose(u, want_u, atol=1e-10 * scale)
    # and the value is the H2 norm of those simulated responses (plus D11)
    d = system.dense
    z = d("C1") @ x + d("D12") @ u
    z[0] += d("D11")
    assert result.objective_value == pytest.approx(float(np.sum(z**2)), rel=1e-7)


def test_simulator_agrees_with_the_brute_force_loop():
    """``slspy.Simulator`` with impulse noise on ``w_j`` gives the same ``x``, ``u`` as the loop written here."""
    system = random_plant(**LQG_CASES["unstable, D11 and D22"])
    result = (SLS(horizon=10) + H2()).solve(system)
    x, u, _ = brute_force_impulses(system, result.controller, 14)
    for j in (0, 3, 6):
        noise = slspy.noise.ImpulseNoise(n_w=system.n_disturbances, index=j, magnitude=1.0)
        run = slspy.Simulator(system=system, controller=result.controller, noise=noise, horizon=14).run()
        np.testing.assert_allclose(run.x, x[:, :, j], atol=1e-10)
        np.testing.assert_allclose(run.u, u[:, :, j], atol=1e-10)


# -- IOP on stable plants ---------------------------------------------------------------------------------

IOP_CASES = {
    "uncorrelated": dict(n=3, m=2, p=2, rho=0.6, seed=1),
    "correlated": dict(n=3, m=2, p=2, rho=0.6, seed=1, correlated=True),
    "D11 and D22 (G[0] != 0)": dict(n=3, m=1, p=2, rho=0.5, seed=2, correlated=True, D22=True, D11=True),
    "wide": dict(n=3, m=3, p=1, rho=0.5, seed=4),
}


@pytest.mark.parametrize("name", list(IOP_CASES))
def test_iop_h2_on_stable_plants_equals_the_lqg_cost(name):
    system = random_plant(**IOP_CASES[name])
    fir = slspy.LTIFIRSystem.from_lti(system, taps=60)
    result = (slspy.IOP(horizon=40) + slspy.iop.H2()).solve(fir)
    assert result.objective_value == pytest.approx(lqg_reference(system), rel=1e-10)


@pytest.mark.parametrize("name", ["correlated", "D11 and D22 (G[0] != 0)"])
def test_iop_controller_realizes_y_and_x_by_brute_force(name):
    """On the state-space plant: ``u = Y P_yw w`` and ``y = X P_yw w`` (products by a double loop here)."""
    system = random_plant(**IOP_CASES[name])
    fir = slspy.LTIFIRSystem.from_lti(system, taps=50)
    result = (slspy.IOP(horizon=10) + slspy.iop.H2()).solve(fir)
    _, u, y = brute_force_impulses(system, result.controller, 30)
    np.testing.assert_allclose(u, conv(result.maps["Y"], fir.P_yw)[:30], atol=1e-12)
    np.testing.assert_allclose(y, conv(result.maps["X"], fir.P_yw)[:30], atol=1e-12)


def test_iop_concurrent_solves_equal_serial_ones():
    firs = [slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.6, seed=s), taps=80) for s in range(4)]
    algorithm = slspy.IOP(horizon=10) + slspy.iop.H2()
    serial = [algorithm.solve(f) for f in firs]
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(algorithm.solve, firs * 2))
    for a, b in zip(serial * 2, together):
        assert abs(a.objective_value - b.objective_value) <= 1e-10 * a.objective_value
        for key in a.maps:
            np.testing.assert_allclose(a.maps[key], b.maps[key], rtol=0, atol=1e-10)


def test_output_feedback_concurrent_solves_on_one_system_and_every_path():
    system = random_plant(**LQG_CASES["unstable, D11 and D22"])
    for method in ("auto", "direct-kkt"):
        algorithm = SLS(horizon=8, method=method) + H2()
        serial = algorithm.solve(system)
        with ThreadPoolExecutor(4) as pool:
            together = list(pool.map(algorithm.solve, [system] * 4))
        for other in together:
            assert abs(other.objective_value - serial.objective_value) <= 1e-10 * serial.objective_value
            for key in serial.maps:
                np.testing.assert_allclose(other.maps[key], serial.maps[key], rtol=0, atol=1e-10)


# -- python-control and files ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["correlated weights and noises", "unstable, D11 and D22"])
def test_to_control_closes_the_loop_to_the_designed_maps(name, tmp_path):
    """``control.feedback(G, K, sign=+1)`` is the map from a disturbance at the plant input to ``y``:
    ``y = C2 (Phi_xx B2 + Phi_xy D22) + D22 (Phi_ux B2 + Phi_uy D22) + D22`` (coefficient by coefficient)."""
    control = pytest.importorskip("control")
    system = random_plant(**LQG_CASES[name])
    d = system.dense
    B2, C2, D22 = d("B2"), d("C2"), d("D22")
    G = control.ss(d("A"), B2, C2, D22, dt=True)
    result = (SLS(horizon=8) + H2()).solve(system)
    taps = 20
    x = padded(result.maps["xx"], taps) @ B2 + padded(result.maps["xy"], taps) @ D22
    u = padded(result.maps["ux"], taps) @ B2 + padded(result.maps["uy"], taps) @ D22
    want = C2 @ x + D22 @ u
    want[0] += D22
    loop = control.feedback(G, result.controller.to_control(system=system), sign=+1)
    got = markov(loop.A, loop.B, loop.C, loop.D, taps)
    np.testing.assert_allclose(got, want, atol=1e-10 * max(1.0, np.abs(want).max()))
    # the same by to_statespace, and after a save/load round trip of the result and of the controller
    K = result.controller.to_statespace()
    for ctrl in (slspy.SynthesisResult.load(result.save(os.fspath(tmp_path / "r"))).controller,
                 SLSOutputFeedbackController.load(result.controller.save(os.fspath(tmp_path / "c")))):
        K2 = ctrl.to_statespace()
        for a, b in zip((K.A, K.B, K.C, K.D), (K2.A, K2.B, K2.C, K2.D)):
            assert np.array_equal(a, b)
        x1, u1, _ = brute_force_impulses(system, result.controller, 12)
        x2, u2, _ = brute_force_impulses(system, ctrl, 12)
        assert np.array_equal(x1, x2) and np.array_equal(u1, u2)


def test_iop_to_control_closes_the_loop_and_files_keep_it(tmp_path):
    """``feedback(G, K, +1)`` from ``d_u`` to ``y`` is ``W = G + G Y G`` (the IOP map), to rounding."""
    control = pytest.importorskip("control")
    system = random_plant(**IOP_CASES["D11 and D22 (G[0] != 0)"])
    fir = slspy.LTIFIRSystem.from_lti(system, taps=40)
    result = (slspy.IOP(horizon=6) + slspy.iop.H2()).solve(fir)
    Gf = fir.to_lti()
    d = Gf.dense
    G = control.ss(d("A"), d("B2"), d("C2"), d("D22"), dt=True)
    loop = control.feedback(G, result.controller.to_control(system=fir), sign=+1)
    W = fir.G.copy()
    W = conv(conv(fir.G, result.maps["Y"]), fir.G)
    W[: fir.G.shape[0]] += fir.G
    got = markov(loop.A, loop.B, loop.C, loop.D, W.shape[0] + 3)
    np.testing.assert_allclose(got, padded(W, W.shape[0] + 3), atol=1e-10)
    loaded = slspy.SynthesisResult.load(result.save(os.fspath(tmp_path / "iop")))
    for key in result.maps:
        assert np.array_equal(result.maps[key], loaded.maps[key])
    again = IOPController.load(result.controller.save(os.fspath(tmp_path / "k")))
    assert np.array_equal(again.X, result.controller.X) and np.array_equal(again.Y, result.controller.Y)


# -- locality and delays against a plain cvxpy formulation ---------------------------------------------------


def chain_with_sensors(n: int, sensors, sigma: float = 0.5) -> slspy.LTISystem:
    base = slspy.systems.chain(n)
    p = len(sensors)
    C2 = np.zeros((p, n))
    C2[np.arange(p), sensors] = 1.0
    return slspy.LTISystem(
        A=base.dense("A"), B2=base.dense("B2"), B1=np.hstack([np.eye(n), np.zeros((n, p))]),
        D21=np.hstack([np.zeros((p, n)), sigma * np.eye(p)]), C1=np.vstack([np.eye(n), np.zeros((n, n))]),
        D12=np.vstack([np.zeros((n, n)), np.eye(n)]), C2=C2,
    )


LOCAL_CASES = {  # each d is the smallest feasible one (slspy.sls.smallest_feasible_locality)
    "full sensing, d=4, comm 2": (lambda: chain_with_sensors(6, list(range(6))), dict(d=4, comm_speed=2), 8),
    "actuation delay 1": (lambda: chain_with_sensors(8, list(range(8))), dict(d=6, comm_speed=2, act_delay=1), 10),
    "half sensed, comm 3": (lambda: chain_with_sensors(8, [0, 2, 4, 6]), dict(d=5, comm_speed=3), 10),
}


@pytest.mark.parametrize("name", list(LOCAL_CASES))
def test_localized_output_feedback_equals_a_plain_cvxpy_formulation(name):
    make, locality, horizon = LOCAL_CASES[name]
    system = make()
    module = Locality(**locality)
    result = (SLS(horizon=horizon) + H2() + module).solve(system)
    value, maps = cvxpy_output_feedback_h2(system, horizon, module.support(system, horizon))
    assert result.objective_value == pytest.approx(value, rel=1e-6)
    masks = module.support(system, horizon)
    for key in ("xx", "ux", "xy", "uy"):
        got = padded(result.maps[key], horizon + 1)
        assert np.all(got[~masks[key]] == 0.0)
        np.testing.assert_allclose(got, maps[key], atol=1e-5)
    x, u, _ = brute_force_impulses(system, result.controller, horizon + 4)
    want_x, want_u = designed_impulses(system, result.maps, horizon + 4)
    np.testing.assert_allclose(x, want_x, atol=1e-9)
    np.testing.assert_allclose(u, want_u, atol=1e-9)


# -- LQG / LQR weights ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, what", [
    (dict(W=-np.eye(3)), r"noise covariance \[\[W, S\], \[S', V\]\] must be positive semidefinite"),
    (dict(V=np.diag([1.0, -0.01])), r"noise covariance .* smallest eigenvalue is -0.01"),
    (dict(S=10 * np.ones((3, 2))), r"noise covariance .* positive semidefinite"),
    (dict(Q=np.diag([1.0, -0.01, 1.0])), r"weights \[\[Q, N\], \[N', R\]\] must be positive semidefinite"),
    (dict(N=10 * np.ones((3, 2))), r"weights .* positive semidefinite"),
    (dict(R=-np.eye(2)), r"weights .* positive semidefinite"),
])
def test_lqg_refuses_weights_that_are_not_positive_semidefinite(kwargs, what):
    """Reproduction::

        plant = ...  # 3 states, 2 inputs, 2 sensors
        slspy.LQG(W=-np.eye(3)).solve(plant)          # objective 2.25, Sigma with eigenvalues -3.9, -1.0, -0.9
        slspy.LQG(N=10 * np.ones((3, 2))).solve(plant)  # objective -589.7: a "squared H2 norm" below zero

    scipy's DARE solves the equation for any symmetric data, so the answer was a meaningless "optimum".
    The joint matrices ``[[Q, N], [N', R]]`` and ``[[W, S], [S', V]]`` are now checked (the reference:
    their eigenvalues computed here are negative).
    """
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    d = system.dense
    Q, R, N = (kwargs.get(k, v) for k, v in (("Q", d("C1").T @ d("C1")), ("R", d("D12").T @ d("D12")),
                                            ("N", d("C1").T @ d("D12"))))
    W, V, S = (kwargs.get(k, v) for k, v in (("W", d("B1") @ d("B1").T), ("V", d("D21") @ d("D21").T),
                                            ("S", d("B1") @ d("D21").T)))
    low = min(np.linalg.eigvalsh(np.block([[Q, N], [N.T, R]]))[0], np.linalg.eigvalsh(np.block([[W, S], [S.T, V]]))[0])
    assert low < 0  # the independent check: these really are not positive semidefinite
    with pytest.raises(InvalidValueError, match=what):
        slspy.LQG(**kwargs).solve(system)
    if set(kwargs) <= {"Q", "R", "N"}:  # LQR shares the weights' check
        state_feedback = slspy.LTISystem(A=d("A"), B1=np.eye(3), B2=d("B2"), C1=d("C1"), D12=d("D12"))
        with pytest.raises(InvalidValueError, match=what):
            slspy.LQR(**kwargs).solve(state_feedback)


def test_a_non_symmetric_weight_is_named():
    """Reproduction: ``slspy.LQG(Q=np.eye(3) + np.triu(M, 1)).solve(plant)`` raised "the control Riccati
    equation has no stabilizing solution (Matrix q should be symmetric/hermitian.); check
    stabilizability/detectability ...": the advice pointed at the plant, not at ``Q``."""
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    Q = np.eye(3) + np.triu(np.ones((3, 3)), 1)
    with pytest.raises(InvalidValueError, match=r"Q must be symmetric.*\(Q \+ Q'\) / 2") as info:
        slspy.LQG(Q=Q).solve(system)
    assert "stabiliz" not in str(info.value)
    with pytest.raises(InvalidValueError, match="W must be symmetric"):
        slspy.LQG(W=Q).solve(system)
    # the symmetric part is accepted and gives the DARE's answer
    sym = (Q + Q.T) / 2
    d = system.dense
    P = la.solve_discrete_are(d("A"), d("B2"), sym, d("D12").T @ d("D12"))
    assert np.allclose(slspy.LQG(Q=sym).solve(system).values["P"], P, rtol=1e-10, atol=1e-12)


def test_lqg_accepts_valid_given_weights():
    """Positive semidefinite overrides, a singular V (D21 = 0 plants), sparse weights: solved as scipy does."""
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    d = system.dense
    result = slspy.LQG(Q=2 * np.eye(3), W=np.eye(3), V=np.eye(2), S=np.zeros((3, 2))).solve(system)
    P = la.solve_discrete_are(d("A"), d("B2"), 2 * np.eye(3), d("D12").T @ d("D12"))
    Sigma = la.solve_discrete_are(d("A").T, d("C2").T, np.eye(3), np.eye(2))
    np.testing.assert_allclose(result.values["P"], P, rtol=1e-10)
    np.testing.assert_allclose(result.values["Sigma"], Sigma, rtol=1e-10)
    no_sensor_noise = system.with_matrices(D21=np.zeros((2, 5)))
    value = slspy.LQG().solve(no_sensor_noise).objective_value
    assert value == pytest.approx((SLS(horizon=60) + H2()).solve(no_sensor_noise).objective_value, rel=1e-9)


# -- cost estimates ------------------------------------------------------------------------------------------


def test_two_sided_time_estimate_is_honest():
    """Reproduction::

        alg = SLS(horizon=1_000_000) + H2()
        alg.plan(plant)    # direct-twosided: about 1 s (3 states, 2 inputs, 2 sensors)
        alg.solve(plant)   # 343 s

    The estimate counted flops only; the recursions' per-step numpy calls (about 0.5 ms per step) were
    missing, so a long horizon was about 300 times faster on paper. Here a shorter horizon, measured: the
    estimate is within a factor of 10 either way (it was 140 times too low at T = 5000).
    """
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    algorithm = SLS(horizon=4000) + H2()
    (row,) = [r for r in algorithm.plan(system) if r["path"] == "direct-twosided"]
    started = time.perf_counter()
    result = algorithm.solve(system)
    elapsed = time.perf_counter() - started
    assert result.info["path"] == "direct-twosided"
    assert elapsed / 10 <= row["seconds"] <= 10 * elapsed
    assert result.objective_value == pytest.approx(lqg_reference(system), rel=1e-10)


@pytest.mark.parametrize("dims, horizon", [((3, 2, 2), 3000), ((20, 5, 8), 200)])
def test_two_sided_memory_estimate_covers_its_measured_peak(dims, horizon):
    """Reproduction: on 3 states at ``T = 3000`` ``plan`` said 8.5 MB, the solve peaked at 10.6 MB (tracemalloc);
    the block Cholesky factors' per-step arrays were not counted. Now peak <= estimate <= 2 peak."""
    system = random_plant(*dims, rho=0.8, seed=1)
    algorithm = SLS(horizon=horizon) + H2()
    algorithm.solve(system)  # imports and caches first
    (row,) = [r for r in algorithm.plan(system) if r["path"] == "direct-twosided"]
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        algorithm.solve(system)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert peak <= row["memory"] <= 2 * peak


def test_huge_requests_are_refused_at_once():
    """Reproduction::

        (SLS(horizon=10**9) + H2()).solve(plant)                    # 4 minutes, then ResourceLimitError
        (SLS(horizon=10**9) + H2() + Locality(d=4)).solve(plant)    # ran on, filling the memory

    The variable count behind every path's estimate looped over the taps in Python, and the locality patterns
    were built as one list entry per tap before any estimate. Now the count is in closed form and the patterns'
    lists are sized first. 3000 states, and a horizon of 10^9 (with and without locality): refused in
    well under a second each, with the paths' reasons; ``plan`` says the same without solving."""
    eye = sp.eye_array(3000, format="csr")
    big = slspy.LTISystem(A=0.5 * eye, B1=eye, B2=eye, C1=eye, D12=eye, C2=eye, D21=eye)
    small = random_plant(3, 2, 2, rho=0.8, seed=1)
    for system, horizon in ((big, 50), (small, 10**9)):
        algorithm = SLS(horizon=horizon) + H2()
        started = time.perf_counter()
        with pytest.raises(slspy.ResourceLimitError, match="direct-twosided"):
            algorithm.solve(system)
        assert time.perf_counter() - started < 5.0
        assert not any(row["accepted"] and row["fits"] for row in algorithm.plan(system))
    local = SLS(horizon=10**9) + H2() + Locality(d=4, comm_speed=2)
    started = time.perf_counter()
    with pytest.raises(slspy.ResourceLimitError, match="support patterns of 4 maps over 1000000001 taps"):
        local.solve(chain_with_sensors(6, list(range(6))))
    assert time.perf_counter() - started < 5.0
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    with pytest.raises(slspy.ResourceLimitError, match="direct-gram"):
        (slspy.IOP(horizon=10**5) + slspy.iop.H2()).solve(fir)


# -- the output-feedback controller's arguments -----------------------------------------------------------


@pytest.fixture(scope="module")
def of_maps():
    result = (SLS(horizon=5) + H2()).solve(random_plant(3, 2, 2, rho=0.8, seed=1))
    return {f"phi_{k}": np.asarray(v) for k, v in result.maps.items()}


@pytest.mark.parametrize("D22, error, pattern", [
    ("x", InvalidTypeError, "D22 must be a numeric matrix; got the string"),
    ([[1, 2], [3]], DimensionError, "D22 is ragged"),
    (np.full((2, 2), np.nan), InvalidValueError, "D22 contains NaN"),
    (True, InvalidTypeError, "D22 .* boolean"),
    (np.ones((3, 3)), DimensionError, r"D22 must have shape \(2, 2\); got \(3, 3\)"),
    (np.eye(2) * 1j, InvalidValueError, "D22 must be real"),
])
def test_output_feedback_controller_checks_d22(of_maps, D22, error, pattern):
    """Reproduction::

        SLSOutputFeedbackController(**maps, D22="x")            # ValueError: could not convert string to float
        SLSOutputFeedbackController(**maps, D22=[[1, 2], [3]])  # ValueError: inhomogeneous shape
        SLSOutputFeedbackController(**maps, D22=np.full((2, 2), np.nan))  # accepted; every output NaN
    """
    with pytest.raises(error, match=pattern):
        SLSOutputFeedbackController(**of_maps, D22=D22)


def test_output_feedback_controller_d22_sparse_and_dense_agree(of_maps):
    D22 = np.array([[0.3, 0.0], [0.1, -0.2]])
    dense = SLSOutputFeedbackController(**of_maps, D22=D22)
    given_sparse = SLSOutputFeedbackController(**of_maps, D22=sp.csr_array(D22))
    assert np.array_equal(dense.feedthrough, given_sparse.feedthrough)
    with pytest.raises(ValueError):
        dense.D22[0, 0] = 1.0  # read-only


def test_output_feedback_controller_names_every_shape(of_maps):
    """Reproduction: ``SLSOutputFeedbackController(phi_xx=maps["phi_xx"][:3], ...)`` said "phi_ux must have
    shape (3, 2, 3); got (6, 2, 3)": the short map was phi_xx, the message blamed phi_ux."""
    with pytest.raises(DimensionError, match=r"phi_xx \(3, 3, 3\), phi_ux \(6, 2, 3\)"):
        SLSOutputFeedbackController(**{**of_maps, "phi_xx": of_maps["phi_xx"][:3]})
    with pytest.raises(DimensionError, match=r"phi_xx must be \(T\+1, n, n\)"):
        SLSOutputFeedbackController(**{**of_maps, "phi_xx": of_maps["phi_xx"][:, :1]})


# -- bad input to the algorithms --------------------------------------------------------------------------


@pytest.mark.parametrize("horizon, error", [
    (0, InvalidValueError), (-1, InvalidValueError), (2.5, InvalidTypeError), (True, InvalidTypeError),
    ("3", InvalidTypeError), (float("nan"), InvalidTypeError), (None, InvalidTypeError), (3.0, InvalidTypeError),
])
@pytest.mark.parametrize("algorithm", ["SLS", "IOP"])
def test_bad_horizons(algorithm, horizon, error):
    cls = SLS if algorithm == "SLS" else slspy.IOP
    with pytest.raises(error, match="horizon must be an integer >= 1"):
        cls(horizon=horizon)


def test_horizon_one_is_refused_with_the_deadbeat_index_or_solved():
    """SLS output feedback at ``T = 1`` is infeasible for a plant that needs 2 steps (typed, with the fix);
    IOP at ``T = 1`` is a valid (short) design whose maps satisfy achievability."""
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    with pytest.raises(slspy.InfeasibleError, match="horizon >= 2"):
        (SLS(horizon=1) + H2()).solve(system)
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    result = (slspy.IOP(horizon=1) + slspy.iop.H2()).solve(fir)
    X = np.zeros(result.maps["X"].shape)
    X[0] = np.eye(2)
    X += padded(conv(fir.G, result.maps["Y"]), X.shape[0])
    np.testing.assert_allclose(result.maps["X"], X, atol=1e-14)


def test_wrong_systems_and_modules():
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    with pytest.raises(NotSupportedError, match="LTIFIRSystem.from_lti"):
        (slspy.IOP(horizon=3) + slspy.iop.H2()).solve(system)
    with pytest.raises(NotSupportedError, match="SLS needs an LTISystem"):
        (SLS(horizon=3) + H2()).solve(fir)
    with pytest.raises(NotSupportedError, match="use it with slspy.SLS"):
        (slspy.IOP(horizon=3) + H2()).solve(fir)
    with pytest.raises(NotSupportedError, match="use it with slspy.IOP"):
        (SLS(horizon=3) + slspy.iop.H2()).solve(system)
    for bad in ("abc", None, 3):
        with pytest.raises(InvalidValueError, match="system must be a SystemModel"):
            (SLS(horizon=3) + H2()).solve(bad)
        with pytest.raises(InvalidValueError, match="system must be a SystemModel"):
            (slspy.IOP(horizon=3) + slspy.iop.H2()).solve(bad)


def test_a_plant_without_measurements_is_refused_with_the_reason():
    """``state_feedback=False`` with neither ``C2`` nor ``D21``: no measurement at all. SLS cannot make the loop
    FIR (typed InfeasibleError naming (A, C2)); IOP says there is nothing to design."""
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    d = system.dense
    blind = slspy.LTISystem(A=d("A"), B1=d("B1")[:, :3], B2=d("B2"), C1=d("C1"), D12=d("D12"), state_feedback=False)
    assert blind.n_outputs == 0
    with pytest.raises(slspy.InfeasibleError, match=r"\(A, C2\) has 3 unobservable mode"):
        (SLS(horizon=5) + H2()).solve(blind)
    fir = slspy.LTIFIRSystem(G=np.zeros((3, 0, 2)))
    with pytest.raises(InvalidValueError, match="no control inputs or no measurements"):
        (slspy.IOP(horizon=3) + slspy.iop.H2()).solve(fir)


@pytest.mark.parametrize("name", ["Q", "R", "N", "W", "V", "S"])
@pytest.mark.parametrize("bad, error", [
    (np.nan, InvalidValueError), ("x", InvalidTypeError), ([[1, 2], [3]], DimensionError),
    (np.ones((7, 7)), DimensionError), (True, InvalidTypeError), (np.array([[np.inf]]), InvalidValueError),
])
def test_lqg_bad_arguments_are_typed(name, bad, error):
    with pytest.raises(error, match=name):
        slspy.LQG(**{name: bad}).solve(random_plant(3, 2, 2, rho=0.8, seed=1))


def test_iop_mask_that_empties_an_equation_names_the_iop_maps():
    """Reproduction: ``(IOP(horizon=3) + iop.H2() + iop.SupportMask({"X": np.zeros((2, 2), bool)})).solve(fir)``
    said "... (for example Phi_x[1] = I needs the diagonal)": SLS's maps, in an IOP problem. ``X[0] = I``
    when ``G[0] = 0`` (checked here from the plant), so a mask without X's diagonal is infeasible."""
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    assert not np.any(fir.G[0])
    algorithm = slspy.IOP(horizon=3) + slspy.iop.H2() + slspy.iop.SupportMask({"X": np.zeros((2, 2), dtype=bool)})
    with pytest.raises(slspy.InfeasibleError, match=r"in IOP, a mask on X or Z must keep the diagonal of X\[0\]"):
        algorithm.solve(fir)
    diagonal = slspy.iop.SupportMask({"X": np.eye(2, dtype=bool)})
    result = (slspy.IOP(horizon=3) + slspy.iop.H2() + diagonal).solve(fir)
    off = ~np.eye(2, dtype=bool)
    assert np.abs(result.maps["X"][:, off]).max() < 1e-9


@pytest.mark.parametrize("objective", ["HInf", "L1"])
def test_other_objectives_in_output_feedback_against_a_frequency_grid_and_row_sums(objective):
    """``HInf``: the value is ``max_w sigma_max(Z(e^{jw}))`` of the designed ``z`` response (4001-point grid,
    an FIR map's norm is attained to ~1e-9 there); ``L1``: the largest row sum of ``sum_t |Z[t]|``. Both
    controllers realize their maps by brute force."""
    from slspy.sls import L1, HInf

    system = random_plant(4, 2, 3, rho=0.9, seed=1, correlated=True, D22=True)
    module = HInf() if objective == "HInf" else L1()
    result = (SLS(horizon=6) + module).solve(system)
    d = system.dense
    x, u = designed_impulses(system, result.maps, 7)
    Z = d("C1") @ x + d("D12") @ u
    Z[0] += d("D11")
    if objective == "HInf":
        w = np.linspace(0.0, np.pi, 4001)
        Zf = np.einsum("tij,wt->wij", Z, np.exp(-1j * np.outer(w, np.arange(Z.shape[0]))))
        reference = max(np.linalg.norm(M, 2) for M in Zf)
        assert result.objective_value == pytest.approx(reference, rel=1e-7)
    else:
        assert result.objective_value == pytest.approx(np.abs(Z).sum(axis=0).sum(axis=1).max(), rel=1e-7)
    xs, us, _ = brute_force_impulses(system, result.controller, 11)
    want_x, want_u = designed_impulses(system, result.maps, 11)
    np.testing.assert_allclose(xs, want_x, atol=1e-10)
    np.testing.assert_allclose(us, want_u, atol=1e-10)


@pytest.mark.parametrize("kind", ["sls-output", "sls-state", "iop"])
@pytest.mark.parametrize("bad, error, pattern", [
    ("ab", InvalidTypeError, "y must be a numeric vector; got the string"),
    (None, InvalidTypeError, "y must be a numeric vector; it contains None"),
    ("3-long", DimensionError, "y must be a vector of length"),
    ([1.0, float("nan")], InvalidValueError, "y contains NaN"),
    (True, InvalidTypeError, "y must be a numeric vector; got the boolean"),
])
def test_controller_steps_check_the_measurement(kind, bad, error, pattern):
    """Reproduction::

        controller = (SLS(horizon=5) + H2()).solve(plant).controller   # 2 measurements
        controller.output(np.ones(3))    # ValueError: matmul: Input operand 1 has a mismatch ...
        controller.output("ab")          # numpy UFuncTypeError
        iop_controller.output(None)      # array([nan, nan]): None became NaN, silently

    Float arrays of the right length (what the Simulator passes) go through unchanged; anything else is
    converted and checked by name. The results equal a run with the same values given as float arrays.
    """
    if kind == "iop":
        fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
        controller = (slspy.IOP(horizon=4) + slspy.iop.H2()).solve(fir).controller
    elif kind == "sls-state":
        controller = (SLS(horizon=5) + H2()).solve(slspy.systems.chain(2)).controller
    else:
        controller = (SLS(horizon=5) + H2()).solve(random_plant(3, 2, 2, rho=0.8, seed=1)).controller
    p = controller.n_measurements
    if isinstance(bad, str) and bad == "3-long":
        bad = np.ones(p + 1)
    controller.reset()
    with pytest.raises(error, match=pattern):
        controller.output(bad)
    with pytest.raises(error, match=pattern):
        controller.update(bad, np.zeros(controller.n_controls))
    # a list of numbers is accepted and gives the float array's answer; the failed calls changed nothing
    fresh = type(controller)._from_arguments(controller._init_arguments())
    for step in range(3):
        y = [0.5 * step + 1.0, -1.0][:p] + [0.0] * (p - 2)
        u = controller.output(y)
        np.testing.assert_array_equal(u, fresh.output(np.array(y, dtype=float)))
        controller.update(y, u)
        fresh.update(np.array(y, dtype=float), u)


def test_lqg_noise_overrides_design_for_the_given_covariances():
    """Reproduction::

        plant = ...                                   # B1 = [I 0], D21 = [0 0.5 I]
        slspy.LQG(W=2 * np.eye(3)).solve(plant).objective_value           # 6.23
        slspy.LQG().solve(plant.with_matrices(B1=sqrt(2) * B1)).objective_value  # 10.61, the same controller

        slspy.LQG(W=B1c B1c', V=D21c D21c', S=B1c D21c').solve(plant)    # another controller than
        slspy.LQG().solve(plant.with_matrices(B1=B1c, D21=D21c))         # (max |dA| 1.15), cost 8.20 vs 13.72

    The cost used ``trace(B1'PB1)`` with the plant's ``B1`` whatever ``W`` was, and the controller's
    predictor and feed-forward used ``B1 D21'`` instead of the given ``S``. Now a design with overrides is the
    design for a plant with those covariances, checked against the two-DARE reference written here.
    """
    base = random_plant(3, 2, 2, rho=0.8, seed=1)
    d = base.dense
    scaled = base.with_matrices(B1=np.sqrt(2) * d("B1"))
    given = slspy.LQG(W=2 * np.eye(3)).solve(base)
    assert given.objective_value == pytest.approx(lqg_reference(scaled), rel=1e-10)
    correlated = random_plant(3, 2, 2, rho=0.8, seed=1, correlated=True)
    dc = correlated.dense
    same_weights = base.with_matrices(C1=dc("C1"), D12=dc("D12"))
    B1, D21 = dc("B1"), dc("D21")
    given = slspy.LQG(W=B1 @ B1.T, V=D21 @ D21.T, S=B1 @ D21.T).solve(same_weights)
    assert given.objective_value == pytest.approx(lqg_reference(correlated), rel=1e-10)
    # the same controller, so the same loop on the correlated plant
    x1, u1, _ = brute_force_impulses(correlated, given.controller, 30)
    x2, u2, _ = brute_force_impulses(correlated, slspy.LQG().solve(correlated).controller, 30)
    np.testing.assert_allclose(x1, x2, atol=1e-10)
    np.testing.assert_allclose(u1, u2, atol=1e-10)


def test_iop_huge_horizons_are_refused_before_the_mask_is_built():
    """Reproduction::

        (IOP(horizon=10**9) + iop.H2()).solve(fir)    # 6 s and 4 GB (the dense mask of Y) before the refusal
        (IOP(horizon=10**10) + iop.H2()).solve(fir)   # SolverError: estimate raised MemoryError

    The variable count now needs no mask when no constraint restricts ``Y``, and the mask's size is checked
    before it is allocated (a ``ResourceLimitError`` naming it)."""
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    for horizon in (10**9, 10**10):
        started = time.perf_counter()
        with pytest.raises(slspy.ResourceLimitError, match="direct-gram: needs about"):
            (slspy.IOP(horizon=horizon) + slspy.iop.H2()).solve(fir)
        assert time.perf_counter() - started < 2.0
    masked = slspy.IOP(horizon=10**10) + slspy.iop.H2() + slspy.iop.SupportMask({"Y": np.eye(2, dtype=bool)})
    with pytest.raises(slspy.ResourceLimitError, match="support mask of Y over 10000000001 taps"):
        masked.solve(fir)
    # small problems count the same with and without the shortcut: 2 free entries per tap on the diagonal
    result = (slspy.IOP(horizon=5) + slspy.iop.H2() + slspy.iop.SupportMask({"Y": np.eye(2, dtype=bool)})).solve(fir)
    assert result.info["n_variables"] == 6 * 2
    assert (slspy.IOP(horizon=5) + slspy.iop.H2()).solve(fir).info["n_variables"] == 6 * 4


@pytest.mark.parametrize("Q", [np.full((2, 2), 1e308), np.diag([1e308, 1e308])], ids=["full", "diagonal"])
def test_weights_near_the_float_range_give_a_typed_error(Q):
    """Reproduction: ``LQR(Q=np.full((2, 2), 1e308)).solve(chain(2))`` leaked numpy's overflow (a
    RuntimeWarning, an error under -W error) or a ``LinAlgError``; ``Q = diag(1e308)`` a ``LinAlgError:
    Singular matrix`` from the gain."""
    with pytest.raises(InvalidValueError):
        slspy.LQR(Q=Q).solve(slspy.systems.chain(2))


@pytest.mark.parametrize("weights", ["C1", "B1 and D21", "D12"])
def test_h2_weights_in_output_feedback_equal_lqg_on_the_reweighted_plant(weights):
    """``H2(C1=2 C1)`` etc. at ``T = 60`` equals the two-DARE LQG cost of the plant with those matrices."""
    system = random_plant(4, 2, 3, rho=0.9, seed=1, correlated=True, D22=True)
    d = system.dense
    given = {"C1": dict(C1=2 * d("C1")), "B1 and D21": dict(B1=2 * d("B1"), D21=2 * d("D21")),
             "D12": dict(D12=3 * d("D12"))}[weights]
    result = (SLS(horizon=60) + H2(**given)).solve(system)
    assert result.objective_value == pytest.approx(lqg_reference(system.with_matrices(**given)), rel=1e-10)


def test_lqg_result_save_and_load_keep_it_exactly(tmp_path):
    system = random_plant(**LQG_CASES["unstable, D11 and D22"])
    result = slspy.LQG().solve(system)
    loaded = slspy.SynthesisResult.load(result.save(os.fspath(tmp_path / "lqg")))
    assert loaded.objective_value == result.objective_value
    for key, value in result.values.items():
        assert np.array_equal(loaded.values[key], value)
    x1, u1, _ = brute_force_impulses(system, result.controller, 15)
    x2, u2, _ = brute_force_impulses(system, loaded.controller, 15)
    assert np.array_equal(x1, x2) and np.array_equal(u1, u2)


def test_a_controller_record_with_a_bad_value_is_named_a_bad_value(tmp_path):
    """Reproduction (``tests/test_review_files.py::test_controller_records_save_never_writes_are_refused`` failed on
    the branch point): a controller file whose ``sparse`` is an array loaded as "record has wrong arguments (sparse
    must be True or False ...)": ``InvalidTypeError`` is also a ``TypeError``, so it was taken for a wrong
    signature. Now a bad value says "does not make a valid controller"; a wrong keyword still "wrong arguments"."""
    from slspy.controllers.sls import SLSStateFeedbackController
    from slspy.exceptions import DataFileError

    controller = (SLS(horizon=4) + H2()).solve(slspy.systems.chain(3)).controller
    arguments = controller._init_arguments()
    with pytest.raises(DataFileError, match="does not make a valid controller .*sparse must be True or False"):
        SLSStateFeedbackController._from_arguments({**arguments, "sparse": np.ones(3)})
    of = (SLS(horizon=4) + H2()).solve(random_plant(3, 2, 2, rho=0.8, seed=1)).controller
    with pytest.raises(DataFileError, match="does not make a valid controller .*D22 contains NaN"):
        SLSOutputFeedbackController._from_arguments({**of._init_arguments(), "D22": np.full((2, 2), np.nan)})
    with pytest.raises(DataFileError, match="wrong arguments"):
        SLSStateFeedbackController._from_arguments({**arguments, "bogus": 1.0})


def test_solver_settings_are_never_silently_unused():
    """``solver=`` and ``solver_options=`` configure the cvxpy paths, but ``method="auto"`` could pick a
    direct path and drop them without a word, and a named direct path took ``solver_options``::

        r = (SLS(horizon=8, solver_options={"no_such_setting": 1}) + H2()).solve(chain(4, sensor_density=1.0))
        r.info["path"]   # "direct-kkt": the options were never looked at, and nothing said so
        SLS(horizon=8, method="direct-kkt", solver_options={...})   # accepted, options unused

    Now the result names what it did not use (``info["unused_settings"]``), ``method="cvxpy"`` makes them
    apply (Clarabel refuses the unknown setting), and a named direct path with them is refused when the
    algorithm is made. The cvxpy answer with tight tolerances equals the direct one (the reference: the
    direct KKT solve)."""
    plant = slspy.systems.chain(4, sensor_density=1.0)
    tight = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}
    plain = (SLS(horizon=8) + H2()).solve(plant)
    assert plain.info["path"].startswith("direct") and list(plain.info["unused_settings"]) == []
    given = (SLS(horizon=8, solver="CLARABEL", solver_options=tight) + H2()).solve(plant)
    assert given.info["path"] == plain.info["path"]
    assert list(given.info["unused_settings"]) == ["solver", "solver_options"]
    conic = (SLS(horizon=8, method="cvxpy", solver_options=tight) + H2()).solve(plant)
    assert list(conic.info["unused_settings"]) == []
    assert conic.objective_value == pytest.approx(plain.objective_value, rel=1e-7)
    with pytest.raises(InvalidValueError, match="unrecognized solver setting 'no_such_setting'"):
        (SLS(horizon=8, method="cvxpy", solver_options={"no_such_setting": 1}) + H2()).solve(plant)
    for method in ("direct", "direct-kkt"):
        with pytest.raises(InvalidValueError, match="solver_options applies to the cvxpy paths"):
            SLS(horizon=8, method=method, solver_options=tight)
    # IOP: the same record through the shared algorithm
    fir = _fir_plant(P_zw=np.array([np.eye(2), np.eye(2)]))
    base = (slspy.iop.IOP(horizon=4, solver_options=tight) + slspy.iop.H2()).solve(fir)
    assert base.info["path"] == "direct-gram" and list(base.info["unused_settings"]) == ["solver_options"]
    conic = (slspy.iop.IOP(horizon=4, method="cvxpy", solver_options=tight) + slspy.iop.H2()).solve(fir)
    assert conic.objective_value == pytest.approx(base.objective_value, rel=1e-7)
    with pytest.raises(InvalidValueError, match="solver='CLARABEL' applies to the cvxpy paths"):
        slspy.iop.IOP(horizon=4, method="direct-gram", solver="CLARABEL")


def _fir_plant(**weights):
    """``G = z^-1 I + 0.5 z^-2 I`` with the disturbance at the measurement and ``z = u[t-1]`` (or ``weights``)."""
    eye, zero = np.eye(2), np.zeros((2, 2))
    base = dict(P_yw=np.array([eye]), P_zu=np.array([zero, eye]), P_zw=np.array([zero]))
    return slspy.LTIFIRSystem(G=np.array([zero, eye, 0.5 * eye]), **{**base, **weights})


@pytest.mark.parametrize("weights, why", [
    (dict(P_yw=None, P_zu=None, P_zw=None), "no performance outputs"),
    (dict(P_zu=np.zeros((2, 2, 2))), "P_zu = 0"),
    (dict(P_yw=np.zeros((1, 2, 2))), "P_yw = 0"),
])
def test_a_blind_iop_objective_warns_and_solves_on_every_path(weights, why):
    """IOP's H2 on a plant whose ``P_zu`` or ``P_yw`` is empty or zero sees nothing of ``Y`` (item 4 of the
    reliability issue, so far checked for SLS only): ``direct-gram`` reported ``optimal 0.0`` without a
    word, and the cvxpy path failed with a misleading error::

        fir = slspy.LTIFIRSystem(G=np.array([np.zeros((2, 2)), np.eye(2), 0.5 * np.eye(2)]))  # no z, no w
        (IOP(horizon=4, method="cvxpy") + iop.H2()).solve(fir)
        # InvalidValueError: bad solver or solver options for CLARABEL: Cannot combine empty list of tensors

    Now both paths warn ``DegenerateProblemWarning`` naming the cause, and both return the constant,
    ``sum ||P_zw[k]||_F^2`` (computed here from the plant)."""
    fir = _fir_plant(**weights)
    constant = float(np.sum(np.asarray(fir.P_zw) ** 2))
    for method in ("auto", "cvxpy"):
        with pytest.warns(slspy.DegenerateProblemWarning, match=why) as record:
            result = (slspy.iop.IOP(horizon=4, method=method) + slspy.iop.H2()).solve(fir)
        assert result.objective_value == pytest.approx(constant, abs=1e-9)
        assert record[0].filename == __file__  # the warning points at the user's call
    with pytest.warns(slspy.DegenerateProblemWarning) as record:  # SLS's, through the same method
        (SLS(horizon=4) + H2()).solve(slspy.LTISystem(A=0.5 * np.eye(2), B2=np.eye(2), C1=np.eye(2)))
    assert record[0].filename == __file__


def test_a_seeing_iop_objective_does_not_warn():
    """The plant above with ``z = w[t] + w[t-1] + u[t-1]``: no warning, both paths agree, and the cost is at
    least ``||P_zw[0]||_F^2 = 2`` (the input reaches z one step late, so tap 0 cannot be cancelled)."""
    fir = _fir_plant(P_zw=np.array([np.eye(2), np.eye(2)]))
    values = [(slspy.iop.IOP(horizon=4, method=m) + slspy.iop.H2()).solve(fir).objective_value
              for m in ("auto", "cvxpy")]
    assert values[0] >= 2.0 - 1e-9 and values[1] == pytest.approx(values[0], rel=1e-6)
