"""Boundary validation: typed errors for bad input, at construction (matrices, custom systems, objective weights,
from_statespace / from_plant, memory estimates, the CLI's help).

Each reproduction of a defect is a test here, with the reproduction in
its docstring. References are independent: Riccati solutions from scipy, the
CLI's own parser, the docs page's own code.
"""

from __future__ import annotations

import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp

import slspy
from slspy import LQG, LQR, LTISystem, Simulator
from slspy.analysis import check_closed_loop_stability, closed_loop, closed_loop_spectral_radius, h2_norm
from slspy.controllers import StateSpaceController, StaticController
from slspy.controllers.sls import SLSOutputFeedbackController, SLSStateFeedbackController, SparseFIRMap
from slspy.exceptions import (
    DegenerateProblemWarning,
    DimensionError,
    InvalidTypeError,
    InvalidValueError,
    ResourceLimitError,
    SLSpyError,
)
from slspy.noise import FixedNoise, GaussianNoise, ImpulseNoise, UniformNoise
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.sls import L1, Custom, HInf
from slspy.systems import LTIFIRSystem, chain, doubly_stochastic_chain, grid_2d, power_grid, random_chain

ROOT = Path(__file__).resolve().parents[2]


# -- ragged matrices, strings for numbers, flags -----------------------------------------


@pytest.mark.parametrize(
    "build",
    [
        lambda: LTISystem(A=[[1, 2], [3]]),
        lambda: LTISystem(A=[[0.5]], B2=[[1.0, 2.0], [3.0]]),
        lambda: LTISystem(A=[[[1.0, 2.0], [3.0]]]),
        lambda: StateSpaceController(A=[[1.0]], B=[[1.0]], C=[[1.0]], D=[[1.0], [2.0, 3.0]]),
        lambda: StaticController([[1.0, 2.0], [1.0]]),
        lambda: FixedNoise([[1.0, 2.0], [3.0]]),
        lambda: GaussianNoise(2, mean=[[0.0], [0.0, 1.0]]),
    ],
)
def test_ragged_matrices_are_dimension_errors(build):
    """Reproduction: ``LTISystem(A=[[1,2],[3]])`` raised numpy's untyped "inhomogeneous shape" ValueError."""
    with pytest.raises(DimensionError, match="ragged"):
        build()


@pytest.mark.parametrize(
    ("build", "name"),
    [
        (lambda: chain(3, diagonal="x"), "diagonal"),
        (lambda: chain(3, corner="0.4"), "corner"),
        (lambda: chain(3, coupling=None), "coupling"),
        (lambda: chain("3"), "n"),
        (lambda: Locality(d=2, comm_speed="fast"), "comm_speed"),
        (lambda: Locality(d=2, act_delay="none"), "act_delay"),
        (lambda: Locality(d="2"), "d"),
        (lambda: Locality(d=2, graph="ring"), "graph"),
        (lambda: ImpulseNoise(n_w=3, index=0, magnitude="big"), "magnitude"),
        (lambda: ImpulseNoise(n_w=3, index=0, magnitude=True), "magnitude"),
        (lambda: GaussianNoise(2, std="1"), "std"),
        (lambda: UniformNoise(2, bound="1"), "bound"),
        (lambda: LTISystem(A="1"), "A"),
        (lambda: LTISystem(A=[["0.5"]]), "A"),
        (lambda: LTISystem(A=[[0.5]], B2=np.array([[True]])), "B2"),
        (lambda: LTISystem(A=[[0.5]], B2=[[object()]]), "B2"),
        (lambda: LTISystem(A=[[0.5]], x0=["1"]), "x0"),
        (lambda: StaticController("1"), "K"),
        (lambda: LTIFIRSystem(G=[[["0.5"]]]), "G"),
    ],
)
def test_strings_and_non_numbers_are_type_errors(build, name):
    """Reproduction: ``chain(3, diagonal="x")``, ``Locality(comm_speed="fast")``, ``ImpulseNoise(magnitude="big")``
    raised untyped ValueErrors; ``LTISystem(A="1")`` parsed the text as 1.0.

    The error is an InvalidTypeError: an slspy error, an InvalidValueError (older handlers) and a TypeError.
    """
    with pytest.raises(InvalidTypeError, match=re.escape(name)) as info:
        build()
    assert isinstance(info.value, SLSpyError) and isinstance(info.value, TypeError)
    assert isinstance(info.value, InvalidValueError)


@pytest.mark.parametrize(
    "build",
    [
        lambda flag: chain(4, sparse=flag),
        lambda flag: doubly_stochastic_chain(4, sparse=flag),
        lambda flag: random_chain(4, rng=0, sparse=flag),
        lambda flag: grid_2d(2, 2, sparse=flag),
        lambda flag: power_grid(3, rng=0, sparse=flag),
        lambda flag: LTISystem(A=[[0.5]], state_feedback=flag),
    ],
)
@pytest.mark.parametrize("flag", ["yes", "no", 1, 0, 1.0])
def test_flags_must_be_booleans(build, flag):
    """Reproduction: ``chain(sparse="yes")`` was accepted (and built a sparse plant, since "yes" is truthy)."""
    with pytest.raises(InvalidTypeError, match="must be True or False"):
        build(flag)


def test_valid_flags_and_numbers_still_work():
    """The checks refuse only what is wrong: numpy scalars, ints for floats and numpy bools pass."""
    a = chain(4, diagonal=np.float32(0.3), corner=np.int64(0), coupling=0, sparse=np.bool_(True))
    assert a.is_sparse and a.dense("A")[0, 0] == 0.0
    assert Locality(d=np.int64(2), comm_speed=np.float64(2), act_delay=1).comm_speed == 2.0
    assert ImpulseNoise(n_w=2, index=1, magnitude=np.int32(3)).generate(1)[0, 1] == 3.0


def test_locality_graph_is_checked_at_construction():
    """Reproduction: ``Locality(graph="ring")`` and a non-square graph failed only at solve time."""
    with pytest.raises(InvalidTypeError):
        Locality(d=2, graph="ring")
    with pytest.raises(DimensionError, match="square"):
        Locality(d=2, graph=np.ones((3, 4)))
    with pytest.raises(DimensionError, match="ragged"):
        Locality(d=2, graph=[[1, 0], [1]])


def test_locality_boolean_graph_is_the_float_graph():
    """A boolean adjacency matrix is a natural graph and stays accepted: the same supports as its 0/1 float copy."""
    n = 6
    g = np.eye(n, dtype=bool) | np.eye(n, k=1, dtype=bool) | np.eye(n, k=-1, dtype=bool)
    system = chain(n)
    a = Locality(d=2, graph=g).support(system, 4)
    b = Locality(d=2, graph=g.astype(float)).support(system, 4)
    c = Locality(d=2, graph=sp.csr_array(g)).support(system, 4)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
        np.testing.assert_array_equal(a[key], c[key])


# -- custom systems that break their declared dimensions ------------------------------------


class _Scalar(slspy.SystemModel):
    """A one-state plant whose z and state lengths can be broken on purpose."""

    n_states = n_inputs = n_disturbances = n_outputs = 1
    n_regulated = 2
    state_feedback = True

    def __init__(self, *, z_len=2, x_len=1, bad_from=0):
        self.z_len, self.x_len, self.bad_from = z_len, x_len, bad_from
        self.reset()

    def reset(self):
        self._x = np.zeros(1)
        self._t = 0

    @property
    def state(self):
        size = self.x_len if self._t >= self.bad_from else 1
        return np.full(size, self._x[0])

    def outputs(self, u, w):
        size = self.z_len if self._t >= self.bad_from else 2
        return self._x.copy(), np.full(size, self._x[0])

    def step(self, u, w):
        self._x = 0.5 * self._x + w + u
        self._t += 1


@pytest.mark.parametrize(("kwargs", "signal", "got"), [(dict(z_len=3), "z", "(3,)"), (dict(x_len=2), "state", "(2,)")])
def test_simulator_checks_z_and_state_lengths(kwargs, signal, got):
    """Reproduction: a custom system returning z or state of the wrong length gave numpy's untyped broadcast error
    in the simulator ("could not broadcast input array from shape (3,) into shape (2,)"); y was checked.
    """
    sim = Simulator(system=_Scalar(**kwargs), controller=StaticController([[-0.1]]), horizon=5)
    with pytest.raises(DimensionError, match=re.escape(f"_Scalar returned {signal} of shape {got} at step 0")):
        sim.run()


def test_simulator_names_the_step_where_a_length_goes_wrong():
    """The error names the step: the plant is right for 3 steps, then returns a 3-vector z."""
    sim = Simulator(system=_Scalar(z_len=3, bad_from=3), horizon=6)
    with pytest.raises(DimensionError, match="at step 3"):
        sim.run()


class _NoRegulated(slspy.SystemModel):
    """A custom system that forgets to declare n_regulated."""

    n_states = n_inputs = n_disturbances = n_outputs = 1

    def reset(self):
        pass

    @property
    def state(self):
        return np.zeros(1)

    def outputs(self, u, w):
        return np.zeros(1), np.zeros(0)

    def step(self, u, w):
        pass


def test_custom_system_without_dimensions_gets_a_typed_error():
    """Reproduction: a custom system without ``n_*`` attributes raised ``AttributeError`` inside the simulator."""
    with pytest.raises(InvalidValueError, match="does not declare n_regulated"):
        Simulator(system=_NoRegulated(), horizon=3)
    broken = _NoRegulated()
    broken.n_regulated = "0"
    with pytest.raises(InvalidTypeError, match="n_regulated must be a non-negative integer"):
        Simulator(system=broken, horizon=3)


# -- analysis with a controller for another plant -------------------------------------------


def test_closed_loop_with_a_controller_for_another_plant():
    """Reproduction: ``analysis.closed_loop(chain(4), LQR().synthesize(chain(5)))`` failed inside numpy matmul."""
    controller = LQR().synthesize(chain(5))
    for call in (closed_loop, closed_loop_spectral_radius):
        with pytest.raises(DimensionError, match=r"reads 5 measurements and drives 5 controls.*4 outputs.*4 inputs"):
            call(chain(4), controller)
    with pytest.raises(DimensionError):
        check_closed_loop_stability(chain(4), controller)
    # the matching plant works, and agrees with the Riccati solution (independent reference)
    system = chain(5)
    P = la.solve_discrete_are(system.dense("A"), np.eye(5), np.eye(5), np.eye(5))
    assert h2_norm(*closed_loop(system, controller)) ** 2 == pytest.approx(np.trace(P), rel=1e-9)


# -- from_statespace keeps or refuses the partition; warns on degenerate ones ----------


control = pytest.importorskip("control")


def _output_feedback_plant(seed=0):
    rng = np.random.default_rng(seed)
    n, nw, nu, nz, ny = 4, 3, 2, 3, 2
    return LTISystem(
        A=0.5 * rng.standard_normal((n, n)) / np.sqrt(n), B1=rng.standard_normal((n, nw)),
        B2=rng.standard_normal((n, nu)), C1=rng.standard_normal((nz, n)), D12=rng.standard_normal((nz, nu)),
        C2=rng.standard_normal((ny, n)), D21=rng.standard_normal((ny, nw)),
    )


def test_from_statespace_state_feedback_refuses_a_real_measurement():
    """Reproduction: ``from_statespace(ss, nmeas=2, ncon=2, state_feedback=True)`` on an output-feedback plant
    silently dropped C2 and D21 and returned a state-feedback plant (the constructor would have refused them).
    """
    ss = _output_feedback_plant().to_control()
    with pytest.raises(InvalidValueError, match="state_feedback=True declares y = x"):
        LTISystem.from_statespace(ss, nmeas=2, ncon=2, state_feedback=True)
    # and the constructor, given the same blocks, refuses them too (one rule)
    plant = _output_feedback_plant()
    with pytest.raises(SLSpyError):
        LTISystem(A=plant.A, B1=plant.B1, B2=plant.B2, C1=plant.C1, D12=plant.D12, C2=plant.C2, D21=plant.D21,
                  state_feedback=True)


def test_from_statespace_state_feedback_accepts_y_equals_x_or_no_measurement():
    """``y = x`` as the measurement block, or no measurement block at all, is state feedback without loss."""
    plant = chain(3)
    with_y = LTISystem.from_statespace(plant.to_control(), nmeas=3, ncon=3, state_feedback=True)
    ss = plant.to_control()
    no_y = LTISystem.from_statespace(control.ss(ss.A, ss.B, ss.C[:6], ss.D[:6], dt=True), nmeas=0, ncon=3,
                                     state_feedback=True)
    for back in (with_y, no_y):
        assert back.state_feedback
        for name in ("A", "B1", "B2", "C1", "D12", "C2"):
            np.testing.assert_array_equal(back.dense(name), plant.dense(name))
    # a 3-output measurement that is not y = x (here -x) is refused
    bad = control.ss(ss.A, ss.B, np.vstack([ss.C[:6], -np.eye(3)]), ss.D, dt=True)
    with pytest.raises(InvalidValueError, match="not the state"):
        LTISystem.from_statespace(bad, nmeas=3, ncon=3, state_feedback=True)


@pytest.mark.parametrize(("nmeas", "ncon", "missing"), [(3, 1, "regulated output z"), (1, 2, "disturbance w")])
def test_from_statespace_warns_when_the_partition_leaves_no_z_or_w(nmeas, ncon, missing):
    """A partition with no z (nmeas = all outputs) or no w (ncon = all inputs) makes H2 identically 0."""
    ss = control.ss(0.5 * np.eye(2), np.ones((2, 2)), np.ones((3, 2)), np.zeros((3, 2)), dt=True)
    with pytest.warns(DegenerateProblemWarning, match=missing):
        LTISystem.from_statespace(ss, nmeas=nmeas, ncon=ncon)


def test_from_statespace_does_not_warn_for_a_proper_partition():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        LTISystem.from_statespace(_output_feedback_plant().to_control(), nmeas=2, ncon=2)


# -- from_plant ---------------------------------------------------------------------------------


def _lq_problem(seed=3, n=4, m=2, p=3):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 1.05 / np.max(np.abs(np.linalg.eigvals(A)))  # open-loop unstable
    B, C = rng.standard_normal((n, m)), rng.standard_normal((p, n))

    def spd(k, shift):
        M = rng.standard_normal((k, k))
        return M @ M.T / k + shift * np.eye(k)

    return A, B, C, spd(n, 0.1), spd(m, 0.5), spd(n, 0.1), spd(p, 0.2)


def _lqg_cost(A, B, C, Q, R, W, V):
    """The LQG cost with the current measurement, from the two DAREs (scipy)."""
    P = la.solve_discrete_are(A, B, Q, R)
    F = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    S = la.solve_discrete_are(A.T, C.T, W, V)
    filtered = S - S @ C.T @ np.linalg.solve(C @ S @ C.T + V, C @ S)
    return float(np.trace(P @ W) + np.trace(F.T @ (R + B.T @ P @ B) @ F @ filtered))


def test_from_plant_blocks_are_the_weights():
    """z'z = x'Qx + u'Ru and the disturbance channels have covariances W and V (the documented convention)."""
    A, B, C, Q, R, W, V = _lq_problem()
    plant = LTISystem.from_plant(A, B, C, Q=Q, R=R, W=W, V=V, dt=0.05)
    d = plant.dense
    np.testing.assert_allclose(d("C1").T @ d("C1"), Q, atol=1e-12)
    np.testing.assert_allclose(d("D12").T @ d("D12"), R, atol=1e-12)
    np.testing.assert_allclose(d("C1").T @ d("D12"), 0, atol=1e-12)
    np.testing.assert_allclose(d("B1") @ d("B1").T, W, atol=1e-12)
    np.testing.assert_allclose(d("D21") @ d("D21").T, V, atol=1e-12)
    np.testing.assert_allclose(d("B1") @ d("D21").T, 0, atol=1e-12)
    np.testing.assert_array_equal(d("C2"), C)
    np.testing.assert_array_equal(d("D11"), 0)
    assert (plant.n_regulated, plant.n_disturbances, plant.dt) == (4 + 2, 4 + 3, 0.05)


def test_from_plant_h2_optimum_is_the_lqg_cost():
    """The H2 optimum on a from_plant system equals the LQG cost from scipy's DAREs: slspy.LQG's value, its
    realized closed loop, and SLS + H2 with a long horizon.
    """
    A, B, C, Q, R, W, V = _lq_problem()
    plant = LTISystem.from_plant(A, B, C, Q=Q, R=R, W=W, V=V)
    reference = _lqg_cost(A, B, C, Q, R, W, V)
    lqg = LQG().solve(plant)
    assert lqg.objective_value == pytest.approx(reference, rel=1e-9)
    assert h2_norm(*closed_loop(plant, lqg.controller)) ** 2 == pytest.approx(reference, rel=1e-9)
    sls = (SLS(horizon=40) + H2()).solve(plant)
    assert sls.objective_value == pytest.approx(reference, rel=1e-6)
    assert h2_norm(*closed_loop(plant, sls.controller)) ** 2 == pytest.approx(reference, rel=1e-6)


def test_from_plant_state_feedback_is_the_lqr_cost():
    """Without C the plant is state feedback and the H2 optimum is trace(P W) (scipy DARE)."""
    A, B, _, Q, R, W, _ = _lq_problem()
    plant = LTISystem.from_plant(A, B, Q=Q, R=R, W=W)
    assert plant.state_feedback and plant.n_disturbances == 4
    P = la.solve_discrete_are(A, B, Q, R)
    reference = float(np.trace(P @ W))
    assert LQR().solve(plant).objective_value == pytest.approx(reference, rel=1e-9)
    assert (SLS(horizon=40) + H2()).solve(plant).objective_value == pytest.approx(reference, rel=1e-6)


def test_from_plant_defaults_and_d22():
    """Defaults are identities; D becomes D22 (kept, not dropped)."""
    A, B, C = np.array([[0.9]]), np.array([[1.0]]), np.array([[1.0], [2.0]])
    plant = LTISystem.from_plant(A, B, C, D=[[0.5], [0.0]])
    np.testing.assert_array_equal(plant.dense("D22"), [[0.5], [0.0]])
    np.testing.assert_allclose(plant.dense("D21") @ plant.dense("D21").T, np.eye(2))
    np.testing.assert_allclose(plant.dense("B1") @ plant.dense("B1").T, np.eye(1))


def test_from_plant_sparse_input_stays_sparse_and_equals_dense():
    A, B, C, Q, R, W, V = _lq_problem()
    dense = LTISystem.from_plant(A, B, C, Q=Q, R=R, W=W, V=V)
    sparse = LTISystem.from_plant(sp.csr_array(A), sp.csr_array(B), sp.csr_array(C), Q=Q, R=R, W=W, V=V)
    assert sparse.is_sparse and not dense.is_sparse
    for name in ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21", "D22"):
        np.testing.assert_allclose(sparse.dense(name), dense.dense(name), atol=1e-15, err_msg=name)


@pytest.mark.parametrize(
    ("kwargs", "exc", "pattern"),
    [
        (dict(Q=[[1.0, 2.0], [0.0, 1.0]]), InvalidValueError, "Q .* must be symmetric"),
        (dict(R=[[0.0]]), InvalidValueError, "R .* must be positive definite"),
        (dict(W=-np.eye(2)), InvalidValueError, "W .* positive semidefinite"),
        (dict(V=[[1.0]]), InvalidValueError, "V describes the measurement, but C is None"),
        (dict(W=np.eye(3)), DimensionError, "W must have shape"),
        (dict(Q="I"), InvalidTypeError, "Q"),
    ],
)
def test_from_plant_bad_weights(kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        LTISystem.from_plant(0.5 * np.eye(2), np.ones((2, 1)), **kwargs)


# -- memory estimate before a dense realization --------------------------------------------


def _localized_controller(n, horizon):
    """A sparse SLS state-feedback controller with banded maps (built without solving)."""
    taps_x = [sp.csr_array((n, n)), sp.identity(n, format="csr")]
    taps_x += [sp.diags_array([0.1 * np.ones(n)], offsets=[0], format="csr") for _ in range(horizon - 1)]
    taps_u = [sp.csr_array((n, n))] + [sp.diags_array([0.05 * np.ones(n)], offsets=[0], format="csr")
                                       for _ in range(horizon)]
    return SLSStateFeedbackController(phi_x=SparseFIRMap(taps_x), phi_u=SparseFIRMap(taps_u))


def test_to_statespace_of_a_3000_state_localized_controller_refuses_before_allocating(monkeypatch):
    """Reproduction: ``to_statespace()`` of a 3000-state localized controller ended in MemoryError (24 GiB).

    Now the size is estimated first; with 1 GiB available the error says what is needed, what is available and
    how many realization states would fit.
    """
    monkeypatch.setattr(slspy._validation, "available_memory", lambda: float(2**30))
    controller = _localized_controller(3000, 20)
    k = 19 * 3000
    with pytest.raises(ResourceLimitError, match="would need .* but only 1 GiB is available") as info:
        controller.to_statespace()
    message = str(info.value)
    assert f"{k} states" in message and "fit" in message and "Simulate" in message
    assert isinstance(info.value, MemoryError)
    assert 8.0 * k * k <= float(re.search(r"\(([0-9.e+]+) bytes\)", message).group(1))  # at least the dense A
    with pytest.raises(ResourceLimitError):
        controller.to_control()


def test_memory_limit_is_settable_and_the_estimate_covers_the_result():
    """``max_bytes=`` is the settable limit; the estimate is at least the bytes of the realization it builds."""
    n, horizon = 5, 6
    controller = _localized_controller(n, horizon)
    ss = controller.to_statespace()
    actual = ss.A.nbytes + ss.B.nbytes + ss.C.nbytes + ss.D.nbytes
    with pytest.raises(ResourceLimitError):
        controller.to_statespace(max_bytes=actual)  # the assembly needs more than the result
    fits = controller.to_statespace(max_bytes=100 * actual)
    np.testing.assert_array_equal(fits.A, ss.A)
    with pytest.raises(InvalidValueError, match="max_bytes"):
        controller.to_statespace(max_bytes=-1)


def test_output_feedback_realization_is_estimated_too():
    T, n, p, m = 3, 2, 1, 1
    rng = np.random.default_rng(0)
    maps = {k: np.concatenate([np.zeros((1, *s)), rng.standard_normal((T, *s))]) for k, s in
            dict(phi_xx=(n, n), phi_ux=(m, n), phi_xy=(n, p), phi_uy=(m, p)).items()}
    maps["phi_xx"][1] = np.eye(n)
    maps["phi_uy"][0] = rng.standard_normal((m, p))
    controller = SLSOutputFeedbackController(**maps)
    with pytest.raises(ResourceLimitError, match=f"{T * (n + p)} states"):
        controller.to_statespace(max_bytes=64)
    assert controller.to_statespace().n_states == T * (n + p)


def test_stability_check_falls_back_to_simulation_when_the_realization_does_not_fit(monkeypatch):
    """auto: a realization too large for memory is not an error; the simulation needs less (no realization).

    The realization (42 states) needs 40 KiB; a 20-step simulation of chain(6) needs 20 * 576 bytes (the
    simulator's own estimate refuses a history that does not fit), so 20 kB separates them.
    """
    system = chain(6)
    controller = (SLS(horizon=8) + H2()).synthesize(system)
    monkeypatch.setattr(slspy._validation, "available_memory", lambda: 20_000.0)
    report = check_closed_loop_stability(system, controller, horizon=20, rng=0)
    assert report.method == "simulation" and report.stable


# -- the CLI's help, and the docs' Bursts example ----------------------------------------------


def test_cli_help_lists_only_commands_that_exist():
    """Reproduction: ``slspy --help`` promised "the paper's demo and more"; every listed command must run --help,
    and every command must be listed.
    """
    from slspy.cli import _parser

    parser = _parser()
    help_text = parser.format_help()
    assert "and more" not in help_text
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    registered = set(sub.choices)
    listed = set(re.findall(r"^    (\w+)\s", help_text, flags=re.M))
    assert listed == registered == {"demo"}
    for command in sorted(listed):
        out = subprocess.run([sys.executable, "-m", "slspy.cli", command, "--help"], capture_output=True, text=True,
                             cwd=ROOT, env={"PYTHONPATH": str(ROOT / "src"), "PATH": ""})
        assert out.returncode == 0, out.stderr
        assert f"usage: slspy {command}" in out.stdout
    version = subprocess.run([sys.executable, "-m", "slspy.cli", "--version"], capture_output=True, text=True,
                             env={"PYTHONPATH": str(ROOT / "src"), "PATH": ""})
    assert version.stdout.strip() == f"slspy {slspy.__version__}"


def _page_namespace(page: str) -> dict:
    text = (ROOT / "docs" / page).read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    namespace: dict = {}
    exec(compile("\n".join(blocks), page, "exec"), namespace)
    return namespace


@pytest.mark.parametrize("rng", [None, 0, 12345, "generator", "seed_sequence"])
def test_docs_bursts_example_passes_check_noise(rng):
    """Reproduction: the docs' ``Bursts`` noise example failed that page's own ``check_noise`` (it re-seeded from
    ``rng`` on every call, so ``rng=None`` or a Generator gave a new realization each time).
    """
    from slspy.testing import check_noise

    Bursts = _page_namespace("writing_components.md")["Bursts"]
    seed = {"generator": np.random.default_rng(5), "seed_sequence": np.random.SeedSequence(5)}.get(rng, rng)
    model = Bursts(2, every=3, rng=seed)
    check_noise(model)
    check_noise(model, horizon=20)
    w = model.generate(9)
    assert np.count_nonzero(w[[1, 2, 4, 5, 7, 8]]) == 0 and np.all(w[[0, 3, 6]] != 0)


def test_sls_page_examples_run():
    """docs/sls.md's from_plant and python-control examples run as written (they assert their own claims)."""
    namespace = _page_namespace("sls.md")
    assert namespace["K"].dt == 0.1


# -- objective weights -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("module", [H2, HInf, L1])
@pytest.mark.parametrize("weight", ["C1", "D12", "B1", "D21", "D11"])
@pytest.mark.parametrize("value, error", [(np.nan, InvalidValueError), ("abc", InvalidValueError),
                                          ([[1.0, 2.0], [3.0]], DimensionError), (True, InvalidValueError),
                                          (np.array([[1 + 2j]]), InvalidValueError)])
def test_objective_weights_are_checked_when_the_module_is_made(module, weight, value, error):
    """A NaN, text, ragged, boolean or complex weight was stored as given and only looked at during the
    solve; a weight the plant does not use was never looked at, so the solve succeeded::

        (SLS(horizon=3) + H2(D21="abc")).solve(slspy.systems.chain(2))    # optimal, "abc" ignored
        (SLS(horizon=3) + H2(D21=float("nan"))).solve(slspy.systems.chain(2))

    Now the module refuses it when it is made, naming the weight."""
    with pytest.raises(error, match=weight):
        module(**{weight: value})


def test_valid_weights_are_kept_as_given():
    """Dense, sparse and list weights are still accepted (and solve as the plant's own matrices do)."""
    import scipy.sparse as sp

    plant = slspy.systems.chain(3)
    eye, zero = np.eye(3), np.zeros((3, 3))
    plain = (SLS(horizon=6) + H2()).solve(plant).objective_value
    for C1 in (np.vstack([eye, zero]), sp.csr_array(np.vstack([eye, zero])), np.vstack([eye, zero]).tolist()):
        assert (SLS(horizon=6) + H2(C1=C1)).solve(plant).objective_value == pytest.approx(plain, rel=1e-12)


def test_custom_objective_that_is_complex_or_not_finite():
    """A Custom function returning a complex expression surfaced as cvxpy's untyped ``ValueError`` ("The
    'minimize' objective must be real valued"), and one with a NaN constant as an error about the cvxpy
    path's result, not about the function::

        f = lambda phi, h: h + 1j
        (SLS(horizon=5) + H2() + Custom(f)).solve(slspy.systems.chain(3))             # ValueError
        g = lambda phi, h: h + float("nan")
        (SLS(horizon=5) + H2() + Custom(g)).solve(slspy.systems.chain(3))             # "CvxpyPath ... nan"

    Both are now ``InvalidValueError`` naming the function."""
    plant = slspy.systems.chain(3)

    def complex_term(phi, h):
        return h + 1j

    def nan_term(phi, h):
        return h + float("nan")

    def nan_alone(phi, h):
        return float("nan")

    for function, text in ((complex_term, "complex"), (nan_term, "NaN"), (nan_alone, "nan")):
        with pytest.raises(InvalidValueError, match=function.__name__) as info:
            (SLS(horizon=5) + H2() + Custom(function)).solve(plant)
        assert text in str(info.value)
