"""Property-based robustness suite: random malformed input to every public constructor and ``solve``.

Every call must end in one of two ways: a typed :class:`slspy.SLSpyError`, or
success with a correct result (checked independently: the conformance checks
of :mod:`slspy.testing`, the SLS/IOP achievability equations evaluated here by
hand, scipy's Riccati solution, the simulation recursion). In both cases
nothing is printed, nothing is written to the working directory, and no
warning other than an slspy warning is issued (numpy ``RuntimeWarning``,
``ComplexWarning``, ``DeprecationWarning``... all count as failures).

``KNOWN_FAILURES`` at the end holds the concrete inputs the properties
found (untyped errors or leaked warnings before their fixes), each run as its
own case: all are fixed, and they stay as regression tests.

The examples are derandomized (the same ones on every run, so a failure is
reproducible); ``SLSPY_EXPLORE=1`` draws fresh ones and shrinks failures.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import warnings

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from sls_helpers import conv

import slspy
import slspy.iop
import slspy.sls
from slspy.controllers import StateSpaceController, StaticController
from slspy.exceptions import SLSpyError, SLSpyWarning
from slspy.noise import (
    ConcatenatedNoise,
    FixedNoise,
    GaussianNoise,
    ImpulseNoise,
    NoiseModel,
    SumNoise,
    UniformNoise,
    ZeroNoise,
)
from slspy.systems import LTIFIRSystem, LTISystem, chain, doubly_stochastic_chain, grid_2d, power_grid, random_chain
from slspy.testing import check_controller, check_noise, check_system

NAN, INF = float("nan"), float("inf")
#: SLSPY_EXPLORE=1: fresh random examples (and shrinking everywhere) instead of the fixed, reproducible ones
_EXPLORE = os.environ.get("SLSPY_EXPLORE") == "1"


def _settings(n: int, *, shrink: bool = True):
    phases = [Phase.explicit, Phase.reuse, Phase.generate] + ([Phase.shrink] if shrink else [])
    return settings(max_examples=n, deadline=None, database=None, phases=phases, derandomize=not _EXPLORE,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                           HealthCheck.data_too_large])


# -- the harness ------------------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _in_directory(path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


def attempt(call):
    """Run ``call()``; return ``(value, None)`` or ``(None, error)`` for a typed slspy error.

    Any other exception propagates (the property fails with the input shown).
    Asserts that nothing was printed, nothing written to the working
    directory and no non-slspy warning issued, whatever the outcome.
    """
    out, err = io.StringIO(), io.StringIO()
    value = error = None
    with tempfile.TemporaryDirectory() as tmp:
        with _in_directory(tmp), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
                warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            try:
                value = call()
            except SLSpyError as exc:
                error = exc
            left = os.listdir(tmp)
    assert out.getvalue() == "" and err.getvalue() == "", f"printed: {out.getvalue()!r} {err.getvalue()!r}"
    assert left == [], f"left on disk: {left}"
    foreign = [f"{w.category.__name__}: {w.message}" for w in record if not issubclass(w.category, SLSpyWarning)]
    assert not foreign, f"non-slspy warnings: {foreign}"
    return value, error


def _moderate(*matrices, limit=1e10):
    """Whether every entry is below ``limit``: components with entries like 1e300 are finite (so valid) but
    overflow within a few steps of the conformance checks' random inputs, which call step/update directly."""
    return all(np.abs(m.data if sp.issparse(m) else np.asarray(m)).max(initial=0.0) < limit for m in matrices)


def quietly(call):
    """``call()`` with slspy warnings allowed (the success-path checks)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SLSpyWarning)
        return call()


# -- malformed values -------------------------------------------------------------------------------------------------

JUNK_SCALARS = [NAN, INF, -INF, "x", "3", "", None, True, False, -1, 0, -0.5, 1.5, 2**40, 1e300, -1e300, 1j,
                1 + 2j, [], [1, 2], [[1, 2], [3]], {}, object(), np.array([]), np.array([NAN]), np.float64(NAN),
                np.int64(-3), np.array(2.0), np.array([[1.0]]), b"1"]
JUNK_MATRICES = [None, "A", [[1, 2], [3]], [[NAN]], [[INF, 0], [0, 1]], [[1j]], np.eye(2) * 1j, np.zeros((0, 0)),
                 np.zeros((2, 3)), np.zeros((3, 2)), np.zeros((2, 2, 2)), np.array([[1, "a"]]), [[True, False]],
                 np.ones((2, 2), dtype=bool), sp.csr_array(np.full((2, 2), NAN)), np.eye(2)[:, :, None], [[[1.0]]],
                 np.array([[None, 1.0]]), np.full((2, 2), 1e308), 0.0, 1.0, np.nan, {"A": 1}, [1.0, 2.0]]

_shapes = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=3)
_float_arrays = hnp.arrays(np.float64, _shapes, elements=st.floats(allow_nan=True, allow_infinity=True, width=64))
_complex_arrays = hnp.arrays(np.complex128, _shapes, elements=st.complex_numbers(max_magnitude=10))
_int_arrays = hnp.arrays(np.int64, _shapes, elements=st.integers(-5, 5))


#: integers: small ones, and sizes so huge that any allocation fails at once. Nothing in between: a size like
#: 40000 makes a dense n x n plant of 13 GB that this shared machine would really try to fill (an OOM kill, not an
#: exception); typed errors for huge-but-allocatable requests are tested with monkeypatched memory limits instead.
_ints = st.one_of(st.integers(-5, 6), st.sampled_from([-(2**31), 10**13, 2**40, 2**62, 2**64]))


def junk_scalar():
    return st.one_of(st.sampled_from(JUNK_SCALARS), st.floats(), _ints, st.text(max_size=3),
                     st.complex_numbers(max_magnitude=5), st.booleans())


def junk_matrix():
    return st.one_of(st.sampled_from(JUNK_MATRICES), _float_arrays, _complex_arrays, _int_arrays, junk_scalar())


def junk():
    return st.one_of(junk_scalar(), junk_matrix())


def good_or(good, bad=None, *, also=()):
    """Mostly a good value, sometimes junk (so that each call has few bad arguments and reaches deep checks)."""
    options = [st.just(good)] + [st.just(a) for a in also]
    return st.one_of(st.one_of(*options), bad if bad is not None else junk())


def small_count(low=1, high=4):
    return st.integers(low, high)


# -- independent checks of a successful result -------------------------------------------------------------------------


def sf_residual(A, B2, phi_x, phi_u):
    """State-feedback achievability, coefficient by coefficient: Phi_x[k+1] = A Phi_x[k] + B2 Phi_u[k] + I delta_k."""
    T, n = phi_x.shape[0] - 1, A.shape[0]
    res = [np.abs(phi_x[0]).max(initial=0.0)]
    for k in range(T + 1):
        nxt = phi_x[k + 1] if k < T else np.zeros_like(phi_x[0])
        res.append(np.abs(nxt - A @ phi_x[k] - B2 @ phi_u[k] - (np.eye(n) if k == 0 else 0)).max(initial=0.0))
    return max(res)


def of_residual(A, B2, C2, maps):
    """Output-feedback achievability [zI-A, -B2] Phi = [I 0], Phi [zI-A; -C2] = [I; 0], by coefficients."""
    xx, ux, xy, uy = (np.asarray(maps[k]) for k in ("xx", "ux", "xy", "uy"))
    T, n = xx.shape[0] - 1, A.shape[0]

    def nxt(a, k):
        return a[k + 1] if k < T else np.zeros_like(a[0])

    res = [np.abs(m[0]).max(initial=0.0) for m in (xx, xy, ux)]
    for k in range(T + 1):
        d = np.eye(n) if k == 0 else 0
        res += [np.abs(nxt(xx, k) - A @ xx[k] - B2 @ ux[k] - d).max(initial=0.0),
                np.abs(nxt(xy, k) - A @ xy[k] - B2 @ uy[k]).max(initial=0.0),
                np.abs(nxt(xx, k) - xx[k] @ A - xy[k] @ C2 - d).max(initial=0.0),
                np.abs(nxt(ux, k) - ux[k] @ A - uy[k] @ C2).max(initial=0.0)]
    return max(res)


def iop_residual(G, maps):
    """X - G Y = I, W - G Z = 0, W - X G = 0, Z - Y G = I (FIR sequences, zero padded)."""
    X, W, Y, Z = (np.asarray(maps[k]) for k in ("X", "W", "Y", "Z"))
    p, m = G.shape[1:]

    def pad(a, n):
        out = np.zeros((n, *a.shape[1:]))
        out[: a.shape[0]] = a
        return out

    terms = [(X, conv(G, Y), np.eye(p)), (W, conv(G, Z), None), (W, conv(X, G), None), (Z, conv(Y, G), np.eye(m))]
    worst = 0.0
    for left, right, eye in terms:
        n = max(left.shape[0], right.shape[0])
        r = pad(left, n) - pad(right, n)
        if eye is not None:
            r[0] -= eye
        worst = max(worst, float(np.abs(r).max(initial=0.0)))
    return worst


def assert_sls_result_is_achievable(system, result):
    d = system.dense
    if "x" in result.maps:
        res = sf_residual(d("A"), d("B2"), np.asarray(result.maps["x"]), np.asarray(result.maps["u"]))
    else:
        res = of_residual(d("A"), d("B2"), d("C2"), result.maps)
    assert res < 1e-6, f"achievability residual {res:.3g}"
    assert np.isfinite(result.objective_value) and result.objective_value >= -1e-9


def assert_simulation_recursion(system, result):
    """x[t+1] = A x[t] + B1 w[t] + B2 u[t] and z[t] = C1 x[t] + D11 w[t] + D12 u[t] on the recorded history."""
    d = system.dense
    x, u, w, z = result.x, result.u, result.w, result.z
    if result.horizon > 1:
        np.testing.assert_allclose(x[1:], x[:-1] @ d("A").T + w[:-1] @ d("B1").T + u[:-1] @ d("B2").T,
                                   rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(z, x @ d("C1").T + w @ d("D11").T + u @ d("D12").T, rtol=1e-10, atol=1e-10)


# -- systems ----------------------------------------------------------------------------------------------------------


@st.composite
def lti_arguments(draw):
    n, m, p = draw(small_count(1, 3)), draw(small_count(1, 2)), draw(small_count(1, 2))
    good = dict(A=0.5 * np.eye(n), B1=np.ones((n, 1)), B2=np.ones((n, m)), C1=np.ones((1, n)), D11=np.zeros((1, 1)),
                D12=np.ones((1, m)), C2=np.ones((p, n)), D21=np.ones((p, 1)), D22=np.zeros((p, m)))
    kwargs = {}
    for name, value in good.items():
        choice = draw(st.sampled_from(["good", "good", "omit", "junk"] if name != "A" else ["good", "good", "junk"]))
        if choice == "good":
            kwargs[name] = value
        elif choice == "junk":
            kwargs[name] = draw(junk_matrix())
    extra = draw(st.sampled_from(["none", "state_feedback", "x0"]))
    if extra == "state_feedback":
        kwargs["state_feedback"] = draw(good_or(False, also=(True,)))
    elif extra == "x0":
        kwargs["x0"] = draw(good_or(np.ones(n)))
    return kwargs


@_settings(60)
@given(kwargs=lti_arguments())
def test_lti_system_constructor(kwargs):
    system, error = attempt(lambda: LTISystem(**kwargs))
    if error is None:
        if _moderate(*system.matrices().values()):
            quietly(lambda: check_system(system))
        A = np.asarray(kwargs["A"], dtype=float)
        assert system.n_states == (A.shape[0] if A.ndim == 2 else 1)
        np.testing.assert_array_equal(system.dense("A"), A.reshape(system.n_states, system.n_states))


GENERATORS = {
    "chain": lambda d: chain(d(good_or(3)), diagonal=d(good_or(0.3)), corner=d(good_or(0.4)),
                             coupling=d(good_or(0.1)), sparse=d(good_or(False, also=(True,)))),
    "doubly_stochastic_chain": lambda d: doubly_stochastic_chain(
        d(good_or(3)), spectral_radius=d(good_or(0.5)), coupling=d(good_or(0.2)),
        actuator_density=d(good_or(1.0, also=(0.5,))), rng=d(good_or(0)), sparse=d(good_or(False, also=(True,)))),
    "random_chain": lambda d: random_chain(d(good_or(3)), rng=d(good_or(1)),
                                           spectral_radius=d(good_or(None, also=(0.9,))),
                                           sparse=d(good_or(False, also=(True,)))),
    "grid_2d": lambda d: grid_2d(d(good_or(2)), d(good_or(2)), diagonal=d(good_or(0.3)), coupling=d(good_or(0.1)),
                                 spectral_radius=d(good_or(None, also=(0.8,))), sparse=d(good_or(False, also=(True,)))),
    "power_grid": lambda d: power_grid(d(good_or(3)), rng=d(good_or(2)), sparse=d(good_or(False, also=(True,))),
                                       dt=d(good_or(0.2)), edge_probability=d(good_or(0.5)),
                                       inertia=d(good_or((1.0, 2.0))), damping=d(good_or((0.5, 1.0))),
                                       susceptance=d(good_or((0.5, 1.0)))),
}


def _generator_case(name):
    @_settings(25)
    @given(data=st.data())
    def case(data):
        system, error = attempt(lambda: GENERATORS[name](data.draw))
        if error is None:
            assert isinstance(system, LTISystem)
            assert all(np.isfinite(m.data if sp.issparse(m) else m).all() for m in system.matrices().values())
            if _moderate(*system.matrices().values()):
                quietly(lambda: check_system(system))

    return case


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_system_generators(name):
    _generator_case(name)()


def test_chain_with_valid_arguments_is_the_hand_built_matrix():
    """The success path of the generator property, checked on one case: chain(4) against its definition."""
    system, error = attempt(lambda: chain(4, diagonal=0.2, corner=0.5, coupling=0.05))
    assert error is None
    A = 0.2 * np.eye(4) + 0.05 * (np.eye(4, k=1) + np.eye(4, k=-1))
    A[0, 0] = A[-1, -1] = 0.5
    np.testing.assert_array_equal(system.dense("A"), A)


@st.composite
def fir_arguments(draw):
    taps, p, m = draw(small_count(1, 3)), draw(small_count(1, 2)), draw(small_count(1, 2))
    kwargs = {"G": draw(good_or(0.1 * np.ones((taps, p, m))))}
    for name, shape in (("P_yw", (taps, p, 1)), ("P_zu", (taps, 1, m)), ("P_zw", (taps, 1, 1))):
        choice = draw(st.sampled_from(["good", "omit", "junk"]))
        if choice == "good":
            kwargs[name] = np.ones(shape)
        elif choice == "junk":
            kwargs[name] = draw(junk_matrix())
    for name in ("n_disturbances", "n_regulated", "source_spectral_radius"):
        if draw(st.booleans()):
            kwargs[name] = draw(junk_scalar())
    return kwargs


@_settings(40)
@given(kwargs=fir_arguments())
def test_lti_fir_system_constructor(kwargs):
    system, error = attempt(lambda: LTIFIRSystem(**kwargs))
    if error is None:
        quietly(lambda: check_system(system))


@_settings(30)
@given(taps=good_or(400, also=(3, 1)), tol=good_or(1e-8), a=st.sampled_from([0.5, 10.0]))
def test_lti_fir_from_lti(taps, tol, a):
    plant = LTISystem(A=[[a]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], C2=[[1.0]])
    system, error = attempt(lambda: LTIFIRSystem.from_lti(plant, taps=taps, tol=tol))
    if error is None:
        assert np.isfinite(np.asarray(system.G)).all()


# -- noise ------------------------------------------------------------------------------------------------------------

NOISE_BUILDERS = {
    "ZeroNoise": lambda d: ZeroNoise(d(good_or(2))),
    "GaussianNoise": lambda d: GaussianNoise(
        d(good_or(2, also=(None,))), mean=d(good_or(0.0, also=(np.zeros(2),))),
        std=d(good_or(None, also=(1.0, np.ones(2)))), rng=d(good_or(0, also=(None, np.random.default_rng(1))))),
    "GaussianNoise(covariance)": lambda d: GaussianNoise(
        2, covariance=d(good_or(np.eye(2), also=(np.diag([1.0, 0.0]),))), rng=0),
    "UniformNoise": lambda d: UniformNoise(d(good_or(2)), low=d(good_or(None, also=(-1.0,))),
                                           high=d(good_or(None, also=(2.0,))), rng=d(good_or(3))),
    "UniformNoise(bound)": lambda d: UniformNoise(2, bound=d(good_or(0.5, also=(np.array([0.5, 1.0]),))), rng=0),
    "FixedNoise": lambda d: FixedNoise(d(good_or(np.ones((8, 2)), also=(np.ones(8),)))),
    "ImpulseNoise": lambda d: ImpulseNoise(n_w=d(good_or(3)), index=d(good_or(1)), magnitude=d(good_or(10.0)),
                                           time=d(good_or(2))),
    "SumNoise": lambda d: SumNoise(*d(st.lists(good_or(ZeroNoise(2), also=(GaussianNoise(2, rng=0),)), max_size=3))),
    "ConcatenatedNoise": lambda d: ConcatenatedNoise(*d(st.lists(good_or(ZeroNoise(1)), max_size=3))),
}

#: builders that still fail (complex arguments leak a ComplexWarning, a covariance of 1e308 an overflow
#: RuntimeWarning); their argument checks live in the noise/models.py constructors


def _check_noise_result(name, model):
    horizon = min(6, model.w.shape[0]) if isinstance(model, FixedNoise) else 6
    block, error = attempt(lambda: model.generate(horizon))
    if error is not None:
        assert isinstance(error, slspy.ResourceLimitError)  # a valid model too big to sample (n_w = 10**13)
        return
    if horizon:  # (FixedNoise([]) holds no sample: only generate(0) applies)
        quietly(lambda: check_noise(model, horizon=horizon))
    assert block.shape == (horizon, model.n_w) and np.isfinite(block).all()
    if name == "ImpulseNoise":
        expected = np.zeros((horizon, model.n_w))
        if model.time < horizon:
            expected[model.time, model.index] = model.magnitude
        np.testing.assert_array_equal(block, expected)
    if name.startswith("UniformNoise"):
        assert (block >= model.low).all() and (block <= model.high).all()


@pytest.mark.parametrize("name", sorted(NOISE_BUILDERS))
def test_noise_constructors(name):
    @_settings(30)
    @given(data=st.data())
    def case(data):
        model, error = attempt(lambda: NOISE_BUILDERS[name](data.draw))
        if error is None:
            _check_noise_result(name, model)

    case()


class _UserNoise(NoiseModel):
    """A user noise model returning whatever block it is given."""

    def __init__(self, n_w, block):
        self.n_w, self._block = n_w, block

    def _generate(self, horizon):
        return self._block


@_settings(80)
@given(block=st.one_of(junk_matrix(), hnp.arrays(np.float64, st.just((5, 2)),
                                                   elements=st.floats(allow_nan=True, allow_infinity=True))))
def test_user_noise_samples_are_checked_at_the_boundary(block):
    """Whatever a user NoiseModel returns, generate() and the Simulator give a typed error or finite samples."""
    model = _UserNoise(2, block)
    value, error = attempt(lambda: model.generate(5))
    if error is None:
        assert value.shape == (5, 2) and np.isfinite(value).all() and not value.flags.writeable
        np.testing.assert_array_equal(value, np.asarray(block, dtype=float))
    plant = LTISystem(A=0.5 * np.eye(2), B1=np.eye(2), C1=np.eye(2))
    result, sim_error = attempt(lambda: slspy.Simulator(system=plant, noise=model, horizon=5).run())
    assert (sim_error is None) == (error is None)
    if sim_error is None:
        assert_simulation_recursion(plant, result)


# -- controllers ------------------------------------------------------------------------------------------------------


@_settings(50)
@given(K=good_or(np.ones((2, 3))))
def test_static_controller_constructor(K):
    controller, error = attempt(lambda: StaticController(K))
    if error is None and _moderate(controller.K):
        quietly(lambda: check_controller(controller))
        y = np.arange(controller.n_measurements, dtype=float)
        np.testing.assert_allclose(controller.output(y), np.asarray(K, dtype=float).reshape(
            controller.n_controls, controller.n_measurements) @ y)


@_settings(50)
@given(A=good_or(0.5 * np.eye(2)), B=good_or(np.ones((2, 1))), C=good_or(np.ones((1, 2))), D=good_or(np.zeros((1, 1))))
def test_state_space_controller_constructor(A, B, C, D):
    controller, error = attempt(lambda: StateSpaceController(A=A, B=B, C=C, D=D))
    if error is None and _moderate(controller.A, controller.B, controller.C, controller.D):
        quietly(lambda: check_controller(controller))


# -- Simulator --------------------------------------------------------------------------------------------------------

_PLANT = chain(2)
_LQR = slspy.LQR().synthesize(_PLANT)


@_settings(60)
@given(
    system=good_or(_PLANT),
    controller=good_or(_LQR, also=(None, StaticController(np.zeros((2, 2))), StaticController(np.zeros((3, 3))))),
    noise=good_or(ZeroNoise(2), also=(None, GaussianNoise(2, rng=4), ImpulseNoise(n_w=2, index=1), ZeroNoise(3))),
    horizon=good_or(7, also=(0, 1, np.int64(3))),
    loop_tolerance=good_or(1e-12),
    max_loop_iterations=good_or(200),
    on_divergence=good_or("warn", also=("raise", "ignore")),
    memory_limit=good_or(None, also=(1e9, 10.0)),
)
def test_simulator(system, controller, noise, horizon, loop_tolerance, max_loop_iterations, on_divergence,
                   memory_limit):
    def run():
        return slspy.Simulator(system=system, controller=controller, noise=noise, horizon=horizon,
                               loop_tolerance=loop_tolerance, max_loop_iterations=max_loop_iterations,
                               on_divergence=on_divergence, memory_limit=memory_limit).run()

    result, error = attempt(run)
    if error is None:
        assert result.horizon == int(horizon)
        assert np.isfinite(result.x).all() and np.isfinite(result.u).all()
        assert_simulation_recursion(system, result)
        if isinstance(controller, StaticController):
            np.testing.assert_allclose(result.u, result.x @ np.asarray(controller.K).T, atol=1e-12)


@_settings(25)
@given(a=st.floats(1.5, 1e6), horizon=st.integers(1, 2000), mode=st.sampled_from(["warn", "raise", "ignore"]))
def test_diverging_simulations_never_leak_numpy_warnings(a, horizon, mode):
    """x[t] = a^t from x[0] = 1: diverges at the first t with a^t > max float (computed in plain floats).

    The history holds x[0..horizon-1], so an overflow first reached at t = horizon is not part of the run.
    """
    plant = LTISystem(A=[[a]], B2=[[1.0]], C1=[[1.0]], x0=[1.0])
    v, k = 1.0, 0
    while np.isfinite(v) and k < horizon - 1:
        v, k = a * v, k + 1
    diverges = not np.isfinite(v)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        try:
            result = slspy.Simulator(system=plant, horizon=horizon, on_divergence=mode).run()
        except slspy.exceptions.DivergenceError as exc:
            assert mode == "raise" and diverges
            result = exc.result
    categories = [w.category for w in record]
    assert categories == ([slspy.exceptions.DivergenceWarning] if diverges and mode == "warn" else [])
    if diverges:
        assert result.metadata["diverged_at"] == k
        assert np.isfinite(result.x[:k]).all() and np.isnan(result.x[k:]).all()
    else:
        assert np.isfinite(result.x).all()


# -- synthesis: SLS modules, SLS(...) and solve ----------------------------------------------------------------------

_SF = chain(3)
_OF = LTISystem(A=_SF.dense("A"), B1=np.hstack([np.eye(3), np.zeros((3, 3))]), B2=np.eye(3),
                C1=np.vstack([np.eye(3), np.zeros((3, 3))]), D12=np.vstack([np.zeros((3, 3)), np.eye(3)]),
                C2=np.eye(3), D21=np.hstack([np.zeros((3, 3)), np.eye(3)]))
S = slspy.sls

SLS_MODULES = {
    "H2": lambda d: S.H2(C1=d(good_or(None, also=(np.eye(3),))), D12=d(good_or(None)), B1=d(good_or(None))),
    "HInf": lambda d: S.HInf(C1=d(good_or(None)), D12=d(good_or(None, also=(np.eye(3),)))),
    "L1": lambda d: S.L1(B1=d(good_or(None, also=(np.eye(3),))), D11=d(good_or(None))),
    "Locality": lambda d: S.Locality(d=d(good_or(2)), comm_speed=d(good_or(2.0)), act_delay=d(good_or(0.0)),
                                     graph=d(good_or(None))),
    "SupportMask": lambda d: S.SupportMask(d(good_or({"x": np.ones((3, 3), bool)},
                                                     also=({"u": np.eye(3, dtype=bool)},)))),
    "Bound": lambda d: S.Bound(d(good_or("u", also=("x",))), upper=d(good_or(10.0)), lower=d(good_or(None))),
    "MapBound": lambda d: S.MapBound(d(good_or("u")), upper=d(good_or(10.0, also=(np.full((3, 3), 10.0),)))),
    "NormBound": lambda d: S.NormBound(d(good_or(S.H2())), d(good_or(100.0))),
    "ElementwiseL1": lambda d: S.ElementwiseL1(d(good_or(None, also=("u",))), weight=d(good_or(1.0))),
    "ActuatorNorm": lambda d: S.ActuatorNorm(weight=d(good_or(1.0)), ord=d(good_or(2, also=(1, np.inf)))),
    "ApproximateAchievability": lambda d: S.ApproximateAchievability(penalty=d(good_or(1.0)),
                                                                     norm=d(good_or("l1", also=("l2",)))),
    "Scale": lambda d: S.Scale(d(good_or(2.0))),
}

#: modules with malformed arguments that still get through: complex weights and bounds (a ComplexWarning:
#: ActuatorNorm, Bound, ElementwiseL1, MapBound) and objective weights of the wrong shape for the system (H2, HInf,
#: L1: an untyped scipy "inconsistent shapes" at solve time; synthesis/sls/objectives.py and norms.py). The
#: approximate design's residual check is skipped: its maps satisfy the equations only approximately, by design.


def _solve_with(module, system, horizon=3):
    algorithm = S.SLS(horizon=horizon)
    if not isinstance(module, S.H2) and not isinstance(module, S.Scale):
        algorithm = algorithm + S.H2()
    return (algorithm + module).solve(system)


@pytest.mark.parametrize("name", sorted(SLS_MODULES))
def test_sls_modules_construct_and_solve(name):
    @_settings(12)
    @given(data=st.data(), system=st.sampled_from([_SF, _OF]))
    def case(data, system):
        module, error = attempt(lambda: SLS_MODULES[name](data.draw))
        if error is not None:
            return
        result, error = attempt(lambda: _solve_with(module, system))
        if error is None and name != "ApproximateAchievability":
            assert_sls_result_is_achievable(system, result)

    case()


@_settings(30)
@given(horizon=good_or(3, also=(1, 2)), method=good_or("auto", also=("direct", "cvxpy")),
       decomposition=good_or("auto", also=(False,)), executor=good_or("serial"),
       memory_limit=good_or(None, also=(1e9, 100.0)), system=good_or(_SF, also=(_OF,)))
def test_sls_constructor_and_solve(horizon, method, decomposition, executor, memory_limit, system):
    def build():
        return S.SLS(horizon=horizon, method=method, decomposition=decomposition, executor=executor,
                     memory_limit=memory_limit) + S.H2()

    algorithm, error = attempt(build)
    if error is None:
        result, error = attempt(lambda: algorithm.solve(system))
        if error is None:
            assert_sls_result_is_achievable(system, result)


@_settings(20)
@given(horizon=good_or(3, also=(2, 5)), method=good_or("auto", also=("direct", "cvxpy")),
       taps=st.sampled_from([2, 4]), mask=good_or(None, also=({"Y": np.ones((2, 2), bool)},)),
       p_zw=good_or(None))
def test_iop_constructor_and_solve(horizon, method, taps, mask, p_zw):
    fir = LTIFIRSystem.from_lti(chain(2), taps=taps, tol=1.0)

    def build():
        algorithm = slspy.IOP(horizon=horizon, method=method) + slspy.iop.H2(P_zw=p_zw)
        if mask is not None:
            algorithm = algorithm + slspy.iop.SupportMask(mask)
        return algorithm

    algorithm, error = attempt(build)
    if error is None:
        result, error = attempt(lambda: algorithm.solve(fir))
        if error is None:
            assert iop_residual(np.asarray(fir.G), result.maps) < 1e-6
            assert np.isfinite(result.objective_value)


@_settings(40)
@given(Q=good_or(None, also=(np.eye(2), 2 * np.eye(2))), R=good_or(None, also=(np.eye(2),)),
       N=good_or(None, also=(np.zeros((2, 2)),)), system=good_or(_PLANT))
def test_lqr(Q, R, N, system):
    result, error = attempt(lambda: slspy.LQR(Q=Q, R=R, N=N).solve(system))
    if error is None:
        d = system.dense
        Qr = d("C1").T @ d("C1") if Q is None else np.asarray(Q, dtype=float)
        Rr = d("D12").T @ d("D12") if R is None else np.asarray(R, dtype=float)
        Nr = d("C1").T @ d("D12") if N is None else np.asarray(N, dtype=float)
        P = la.solve_discrete_are(d("A"), d("B2"), Qr, Rr, s=Nr)
        np.testing.assert_allclose(result.values["P"], P, rtol=1e-8, atol=1e-10)


@_settings(25)
@given(W=good_or(None), V=good_or(None), system=good_or(_OF))
def test_lqg(W, V, system):
    result, error = attempt(lambda: slspy.LQG(W=W, V=V).solve(system))
    if error is None:
        quietly(lambda: check_controller(result.controller))
        # the loop is stable: its spectral radius from the realization, by numpy's eigenvalues
        from slspy.analysis import closed_loop

        rho = max(abs(np.linalg.eigvals(closed_loop(system, result.controller)[0])))
        assert rho < 1


@_settings(40)
@given(system=junk(), algorithm=st.sampled_from(["sls", "sls_of", "iop", "lqr", "lqg"]))
def test_solve_with_a_malformed_system(system, algorithm):
    build = {
        "sls": lambda: S.SLS(horizon=3) + S.H2(),
        "sls_of": lambda: S.SLS(horizon=3) + S.H2() + S.Locality(d=1),
        "iop": lambda: slspy.IOP(horizon=3) + slspy.iop.H2(),
        "lqr": slspy.LQR,
        "lqg": slspy.LQG,
    }[algorithm]()
    result, error = attempt(lambda: build.solve(system))
    assert error is not None, f"{algorithm}.solve accepted {system!r}"


# -- inputs that failed, one by one (found by the properties above) ------------------------------------------------
# Each must give a typed SLSpyError (or be refused at construction) with nothing printed, written or warned.

_FIR = LTIFIRSystem.from_lti(chain(2), taps=2, tol=1.0)

KNOWN_FAILURES = {
    # _validation.as_matrix: np.iscomplexobj on a ragged list raises ValueError before the conversion's try
    "LTISystem(D21=ragged)": lambda: LTISystem(A=[[0.5]], B1=[[1.0]], C2=[[1.0]], D21=[[1, 2], [3]]),
    "StaticController(ragged)": lambda: StaticController([[1, 2], [3]]),
    # generators: arguments converted with float()/bool() (TypeError, ValueError)
    "chain(sparse=array([]))": lambda: chain(3, sparse=np.array([])),
    "chain(corner=1j)": lambda: chain(3, corner=1j),
    "chain(coupling=None)": lambda: chain(3, coupling=None),
    "chain(coupling='x')": lambda: chain(3, coupling="x"),
    # LTIFIRSystem arguments
    "LTIFIRSystem(G=0j)": lambda: LTIFIRSystem(G=0j),
    "LTIFIRSystem(G='x')": lambda: LTIFIRSystem(G="x"),
    "LTIFIRSystem(P_zw='A')": lambda: LTIFIRSystem(G=np.full((1, 1, 1), 0.1), P_zu=np.ones((1, 1, 1)), P_zw="A"),
    "LTIFIRSystem(P_zu=ragged)": lambda: LTIFIRSystem(G=np.full((1, 1, 1), 0.1), P_zu=[[1, 2], [3]]),
    "LTIFIRSystem(source_spectral_radius=1j)": lambda: LTIFIRSystem(G=np.full((1, 1, 1), 0.1),
                                                                     source_spectral_radius=1j),
    "LTIFIRSystem(source_spectral_radius='x')": lambda: LTIFIRSystem(G=np.full((1, 1, 1), 0.1),
                                                                      source_spectral_radius="x"),
    "from_lti(tol=array([]))": lambda: LTIFIRSystem.from_lti(chain(2), taps=3, tol=np.array([])),
    "from_lti(tol=1j)": lambda: LTIFIRSystem.from_lti(chain(2), taps=3, tol=1j),
    "from_lti(tol='x')": lambda: LTIFIRSystem.from_lti(chain(2), taps=3, tol="x"),
    "StateSpaceController(A=ragged)": lambda: StateSpaceController(A=[[1, 2], [3]], B=np.ones((2, 1)),
                                                                   C=np.ones((1, 2)), D=[[0.0]]),
    "GaussianNoise(mean=complex[])": lambda: GaussianNoise(2, mean=np.array([], dtype=complex), rng=0),
    "GaussianNoise(covariance=1e308)": lambda: GaussianNoise(2, covariance=np.full((2, 2), 1e308), rng=0),
    "Locality(act_delay=1j)": lambda: S.Locality(d=2, comm_speed=2.0, act_delay=1j),
    "Bound(lower=complex[])": lambda: _solve_with(S.Bound("u", upper=10.0, lower=np.array([], dtype=complex)), _SF),
    "MapBound(upper=complex[])": lambda: _solve_with(S.MapBound("u", upper=np.array([], dtype=complex)), _SF),
    "H2(B1=complex[])": lambda: _solve_with(S.H2(B1=np.array([], dtype=complex)), _SF),
    "HInf(D12=ragged)": lambda: _solve_with(S.HInf(D12=[[1, 2], [3]]), _SF),
    "HInf(D12=eye(3)) on n_z=6": lambda: _solve_with(S.HInf(D12=np.eye(3)), _SF),
    "SLS(decomposition=array([]))": lambda: S.SLS(horizon=3, decomposition=np.array([])),
    "ElementwiseL1(weight=complex[])": lambda: _solve_with(S.ElementwiseL1(weight=np.array([], dtype=complex)), _SF),
    "iop.H2(P_zw={})": lambda: (slspy.IOP(horizon=3) + slspy.iop.H2(P_zw={})).solve(_FIR),
    "iop.H2(P_zw='x')": lambda: (slspy.IOP(horizon=3) + slspy.iop.H2(P_zw="x")).solve(_FIR),
    "LQR(N=ragged)": lambda: slspy.LQR(N=[[1, 2], [3]]).solve(_PLANT),
    "LQR(Q=1e308)": lambda: slspy.LQR(Q=np.full((2, 2), 1e308)).solve(_PLANT),
    # numpy overflow warnings leak from the truncation of an unstable plant (the divergence tests)
    "from_lti(A=10, taps=400)": lambda: LTIFIRSystem.from_lti(
        LTISystem(A=[[10.0]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], C2=[[1.0]]), taps=400),
    # noise constructors: ComplexWarning from a complex (empty) bound
    "UniformNoise(bound=complex[])": lambda: UniformNoise(2, bound=np.array([], dtype=complex), rng=0),
    "UniformNoise(high=complex[])": lambda: UniformNoise(2, high=np.array([], dtype=complex), rng=3),
    "ImpulseNoise(magnitude=None)": lambda: ImpulseNoise(n_w=3, index=1, magnitude=None),
    "ImpulseNoise(magnitude='x')": lambda: ImpulseNoise(n_w=3, index=1, magnitude="x"),
    # SLS objectives: complex (empty) weight, weights of the wrong shape for the system
    "ActuatorNorm(weight=complex[])": lambda: _solve_with(S.ActuatorNorm(weight=np.array([], dtype=complex)), _SF),
    "H2(C1=eye(3)) on n_z=6": lambda: _solve_with(S.H2(C1=np.eye(3)), _OF),
    "L1(B1=eye(3)) on n_w=6": lambda: _solve_with(S.L1(B1=np.eye(3)), _OF),
    # found by SLSPY_EXPLORE runs after the merges: allocations before validation, arrays as choices, seeds
    "GaussianNoise(n_w=10**13)": lambda: GaussianNoise(10**13, rng=0),
    "GaussianNoise(covariance=ragged)": lambda: GaussianNoise(covariance=[[1, 2], [3]], rng=0),
    "UniformNoise(rng=np.int64(-3))": lambda: UniformNoise(2, rng=np.int64(-3)),
    "random_chain(10**13)": lambda: slspy.systems.random_chain(10**13, rng=1),
    "chain(10**7) dense": lambda: chain(10**7),
    "ApproximateAchievability(norm=array)": lambda: S.ApproximateAchievability(norm=np.array(["l1", "l2"])),
    "LTIFIRSystem(G=complex)": lambda: LTIFIRSystem(G=np.array(0j), P_yw=np.ones((1, 1, 1)), P_zu=np.ones((1, 1, 1)),
                                                    P_zw=np.ones((1, 1, 1))),
    "LTIFIRSystem(n_disturbances=10**13)": lambda: LTIFIRSystem(G=np.full((1, 1, 1), 0.1), P_zu=np.ones((1, 1, 1)),
                                                                P_zw=np.ones((1, 1, 1)), n_disturbances=10**13),
    "from_lti(taps=10**13)": lambda: LTIFIRSystem.from_lti(chain(2), taps=10**13),
}

#: accepted before i11-plants although malformed (a string is not a number); refused now
KNOWN_ACCEPTED = {
    "FixedNoise('3')": lambda: FixedNoise("3"),
    "LTISystem(A='0.5')": lambda: LTISystem(A="0.5"),
    "GaussianNoise(2, mean='1')": lambda: GaussianNoise(2, mean="1", rng=0),
}


@pytest.mark.parametrize("name", sorted(KNOWN_FAILURES))
def test_known_failures_give_typed_errors(name):
    value, error = attempt(KNOWN_FAILURES[name])
    if name.startswith("from_lti(A=10"):
        return  # the only defect here is the leaked RuntimeWarning, asserted by attempt()
    assert error is not None, f"{name} was accepted"


@pytest.mark.parametrize("name", sorted(KNOWN_ACCEPTED))
def test_strings_are_not_numbers(name):
    _, error = attempt(KNOWN_ACCEPTED[name])
    assert error is not None, f"{name} was accepted"


# -- MPC: constraints, disturbances, terminal sets, SLSMPC, its controller --------------------------------------------
# (after the KNOWN_FAILURES table, which stays the first suite's; the MPC, analysis, FIR, persistence, plotting and
# conformance-check properties below came later; tests/robustness/test_errors.py holds the regressions they found)

from slspy.mpc import (  # noqa: E402
    SLSMPC,
    LinearConstraint,
    LocallyBoundedDisturbance,
    MPCController,
    PolytopicDisturbance,
    TerminalSet,
    locality_masks,
)

_MPC_PLANT = LTISystem(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])

MPC_SETS = {
    "LinearConstraint": lambda d: LinearConstraint(d(good_or(np.eye(2), also=(sp.csr_array(np.eye(2)), [[1.0, 0.0]]))),
                                                   lower=d(good_or(-1.0, also=(None, [-1.0, -2.0]))),
                                                   upper=d(good_or(1.0, also=(None, INF)))),
    "PolytopicDisturbance": lambda d: PolytopicDisturbance(d(good_or(np.eye(2))), lower=d(good_or(-0.01)),
                                                           upper=d(good_or(0.01, also=(None,)))),
    "LocallyBoundedDisturbance": lambda d: LocallyBoundedDisturbance(sigma=d(good_or(0.01, also=(0.0,)))),
}


@pytest.mark.parametrize("name", sorted(MPC_SETS))
def test_mpc_sets_constructors(name):
    @_settings(40)
    @given(data=st.data())
    def case(data):
        value, error = attempt(lambda: MPC_SETS[name](data.draw))
        if error is None:
            if name == "LinearConstraint":
                K = value.dense_K()
                assert K.ndim == 2 and np.isfinite(K).all() and value.lower.shape == value.upper.shape == (K.shape[0],)
                assert (value.lower <= value.upper).all() and not np.isnan(value.lower).any()
            elif name == "PolytopicDisturbance":
                G = value.dense_G()
                assert G.ndim == 2 and np.isfinite(G).all() and (value.lower <= value.upper).all()
            else:
                assert np.isfinite(value.sigma) and value.sigma >= 0

    case()


def _riccati_finite_horizon(A, B, Q, R, T):
    """Cost-to-go x' P x of sum_{k<T} x'Qx + sum_{k<T-1} u'Ru (P_{T-1} = Q, backward recursion) and u(0)'s gain."""
    P, K = Q, np.zeros((B.shape[1], A.shape[0]))
    for _ in range(T - 1):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ A - A.T @ P @ B @ K
    return P, K


def _check_mpc_result(mpc, x0, result, *, tol=1e-5):
    """The predicted trajectory obeys x(k+1) = A x(k) + B2 u(k), the constraints, and the reported cost."""
    A, B = mpc.A.toarray(), mpc.B2.toarray()
    xp, up = result.x_pred, result.u_pred
    T = mpc.horizon
    assert xp.shape == (T, mpc.n_states) and up.shape == (T - 1, mpc.n_inputs)
    np.testing.assert_allclose(xp[0], x0, atol=1e-12)
    np.testing.assert_allclose(xp[1:], xp[:-1] @ A.T + up @ B.T, atol=tol * (1 + np.abs(xp).max()))
    np.testing.assert_allclose(result.u, up[0], atol=1e-12)
    Qs = mpc.Q_sqrt.toarray() if sp.issparse(mpc.Q_sqrt) else np.asarray(mpc.Q_sqrt)
    Rs = mpc.R_sqrt.toarray() if sp.issparse(mpc.R_sqrt) else np.asarray(mpc.R_sqrt)
    cost = sum(float(np.sum((Qs @ x) ** 2)) for x in xp) + sum(float(np.sum((Rs @ u) ** 2)) for u in up)
    np.testing.assert_allclose(result.objective_value, cost, rtol=1e-5, atol=1e-7)
    if not mpc.soft_constraints:
        for constraints, signal in ((mpc.state_constraints, xp[1:]), (mpc.input_constraints, up)):
            for c in constraints:
                v = signal @ c.dense_K().T
                assert (v >= c.lower - tol).all() and (v <= c.upper + tol).all()
    if not (mpc.state_constraints or mpc.input_constraints or mpc.disturbance or mpc.terminal_set) \
            and mpc.locality is None:
        P, K = _riccati_finite_horizon(A, B, Qs.T @ Qs, Rs.T @ Rs, T)
        np.testing.assert_allclose(result.objective_value, x0 @ P @ x0, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(result.u, -K @ x0, rtol=1e-4, atol=1e-6)


@_settings(30)
@given(system=good_or(_MPC_PLANT, also=(chain(2),)), horizon=good_or(3, also=(2, 4)),
       locality=good_or(None, also=(1, 2)), Q_sqrt=good_or(None, also=(2 * np.eye(2),)),
       R_sqrt=good_or(None, also=(np.eye(1),)),
       state_constraints=good_or(None, also=([LinearConstraint(np.eye(2), lower=-5, upper=5)],)),
       input_constraints=good_or(None, also=(LinearConstraint([[1.0]], lower=-3, upper=3),)),
       disturbance=good_or(None, also=(LocallyBoundedDisturbance(sigma=0.01),
                                       PolytopicDisturbance(np.eye(2), lower=-0.01, upper=0.01))),
       method=good_or("centralized", also=("admm",)), soft_constraints=good_or(False, also=(True,)),
       penalty=good_or(1e4), solver_options=good_or(None, also=({},)), admm_options=good_or(None, also=({},)))
def test_slsmpc_constructor(system, horizon, locality, Q_sqrt, R_sqrt, state_constraints, input_constraints,
                            disturbance, method, soft_constraints, penalty, solver_options, admm_options):
    mpc, error = attempt(lambda: SLSMPC(system, horizon=horizon, locality=locality, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt,
                                        state_constraints=state_constraints, input_constraints=input_constraints,
                                        disturbance=disturbance, method=method, soft_constraints=soft_constraints,
                                        penalty=penalty, solver_options=solver_options, admm_options=admm_options))
    if error is None and mpc.method == "centralized":
        x0 = np.array([0.5, -0.2])
        result, error = attempt(lambda: quietly(lambda: mpc.solve(x0)))
        if error is None:
            _check_mpc_result(mpc, x0, result)


_MPC = SLSMPC(_MPC_PLANT, horizon=4, input_constraints=[LinearConstraint([[1.0]], lower=-2, upper=2)])


@_settings(60)
@given(x=st.one_of(junk(), hnp.arrays(np.float64, st.just((2,)), elements=st.floats(-1e3, 1e3))))
def test_slsmpc_solve(x):
    result, error = attempt(lambda: quietly(lambda: _MPC.solve(x)))
    if error is None:
        _check_mpc_result(_MPC, np.asarray(x, dtype=float).reshape(-1), result)  # (a (1, n) row is accepted)


@_settings(25)
@given(y=st.one_of(junk(), st.just(np.array([0.5, 0.0]))), u=good_or(np.zeros(1)))
def test_mpc_controller_output_and_update(y, u):
    controller = MPCController(_MPC)

    def step():
        out = controller.output(y)
        controller.update(y, u)
        return out

    out, error = attempt(step)
    if error is None:
        np.testing.assert_allclose(out, _MPC.solve(np.asarray(y, dtype=float).reshape(-1)).u, atol=1e-6)
        assert controller.step_count == 1


@_settings(15)
@given(mpc=good_or(_MPC), horizon=good_or(4, also=(1,)))
def test_mpc_controller_in_the_simulator(mpc, horizon):
    """MPCController(mpc) and mpc.controller() in closed loop: u(t) is the MPC's u(0) from x(t)."""
    def run():
        controller = MPCController(mpc)
        plant = LTISystem(A=_MPC_PLANT.dense("A"), B2=_MPC_PLANT.dense("B2"), x0=[0.5, 0.0])
        return controller, slspy.Simulator(system=plant, controller=controller, horizon=horizon).run()

    value, error = attempt(lambda: quietly(run))
    if error is None:
        controller, result = value
        for t in range(result.horizon):
            np.testing.assert_allclose(result.u[t], _MPC.solve(result.x[t]).u, atol=1e-6)
        assert_simulation_recursion(_MPC_PLANT, result)


@_settings(40)
@given(A=good_or(_MPC_PLANT.dense("A")), B2=good_or(_MPC_PLANT.dense("B2")), locality=good_or(2, also=(None, 1)))
def test_locality_masks(A, B2, locality):
    masks_, error = attempt(lambda: locality_masks(A, B2, locality))
    if error is None:
        mx, mu = masks_
        Ad, Bd = _as_2d(A), _as_2d(B2)
        n = Ad.shape[0]
        if locality is None:  # no locality: full supports
            np.testing.assert_array_equal(mx.toarray(), np.ones((n, n)))
            np.testing.assert_array_equal(mu.toarray(), np.ones((Bd.shape[1], n)))
            return
        reach = np.eye(n, dtype=bool)
        for _ in range(min(int(locality), n + 1) - 1):
            reach = reach | ((np.abs(Ad) > 0).astype(int) @ reach.astype(int) > 0)
        np.testing.assert_array_equal(mx.toarray() != 0, reach)
        np.testing.assert_array_equal(mu.toarray() != 0, (np.abs(Bd).T > 0).astype(int) @ reach.astype(int) > 0)


_K_TERMINAL = np.array([[-10.0, -11.0]])  # A + B2 K stable (eigenvalues 0.5 +- ... inside the unit circle)


@_settings(30)
@given(A=good_or(_MPC_PLANT.dense("A")), B2=good_or(_MPC_PLANT.dense("B2")), K=good_or(_K_TERMINAL, also=(None,)),
       state_constraints=good_or([LinearConstraint(np.eye(2), lower=-1, upper=1)]),
       input_constraints=good_or(None, also=([LinearConstraint([[1.0]], lower=-2, upper=2)],)),
       disturbance=good_or(None, also=(LocallyBoundedDisturbance(sigma=0.001),)),
       max_steps=good_or(200), max_rows=good_or(20000), prune=good_or(True, also=(False,)), tol=good_or(1e-9))
def test_terminal_set_maximal(A, B2, K, state_constraints, input_constraints, disturbance, max_steps, max_rows, prune,
                              tol):
    ts, error = attempt(lambda: TerminalSet.maximal(A, B2, K, state_constraints=state_constraints,
                                                    input_constraints=input_constraints, disturbance=disturbance,
                                                    max_steps=max_steps, max_rows=max_rows, prune=prune, tol=tol))
    if error is None:
        assert ts.is_invariant()
        # independent: points of the set stay in it under A_cl (= A + B2 K), and satisfy the state box
        rng = np.random.default_rng(0)
        for x in rng.uniform(-1, 1, size=(50, ts.n_states)):
            if ts.contains(x):
                assert ts.contains(ts.A_cl @ x, tol=1e-7)
                assert np.abs(x).max() <= 1 + 1e-7
        np.testing.assert_allclose(ts.A_cl, np.asarray(A, dtype=float) + np.asarray(B2, dtype=float) @ ts.K,
                                   atol=1e-12)


_TERMINAL = TerminalSet.maximal(_MPC_PLANT.dense("A"), _MPC_PLANT.dense("B2"), _K_TERMINAL,
                                state_constraints=[LinearConstraint(np.eye(2), lower=-1, upper=1)])


@_settings(60)
@given(x=st.one_of(junk(), hnp.arrays(np.float64, st.just((2,)), elements=st.floats(-2, 2))), tol=good_or(1e-9))
def test_terminal_set_contains_and_gauge(x, tol):
    inside, error = attempt(lambda: _TERMINAL.contains(x, tol=tol))
    gauge, gauge_error = attempt(lambda: _TERMINAL.gauge(x))
    if error is None:
        xv = np.asarray(x, dtype=float).reshape(-1)  # (a (1, n) row is accepted)
        assert inside == bool((_TERMINAL.F @ xv <= _TERMINAL.f + float(tol) * (1 + np.abs(_TERMINAL.f))).all())
    if gauge_error is None:
        xv = np.asarray(x, dtype=float).reshape(-1)
        assert gauge == pytest.approx(max(0.0, float((_TERMINAL.F @ xv / _TERMINAL.f).max())), abs=1e-12)


@_settings(25)
@given(F=good_or(_TERMINAL.F), f=good_or(_TERMINAL.f), A_cl=good_or(_TERMINAL.A_cl), K=good_or(_TERMINAL.K),
       steps=good_or(0))
def test_terminal_set_constructor(F, f, A_cl, K, steps):
    ts, error = attempt(lambda: TerminalSet(F, f, A_cl, K, steps=steps))
    if error is None:
        assert ts.F.shape[0] == ts.f.shape[0] and ts.A_cl.shape == (ts.n_states, ts.n_states)
        assert np.isfinite(ts.F).all() and np.isfinite(ts.A_cl).all() and np.isfinite(ts.K).all()


@_settings(20)
@given(terminal_set=good_or(_TERMINAL), terminal_cost=good_or(0.0, also=(1.0,)))
def test_slsmpc_terminal_ingredients(terminal_set, terminal_cost):
    mpc, error = attempt(lambda: SLSMPC(_MPC_PLANT, horizon=4, terminal_set=terminal_set,
                                        terminal_cost=terminal_cost))
    if error is None:
        x0 = np.array([0.3, 0.0])
        result, error = attempt(lambda: quietly(lambda: mpc.solve(x0)))
        if error is None:
            assert mpc.terminal_set is None or mpc.terminal_set.contains(result.x_pred[-1], tol=1e-6)
            np.testing.assert_allclose(result.x_pred[1:], result.x_pred[:-1] @ mpc.A.toarray().T
                                       + result.u_pred @ mpc.B2.toarray().T, atol=1e-6)


# -- analysis: norms, spectral radius, closed-loop stability -----------------------------------------------------------

from slspy import analysis  # noqa: E402
from slspy import fir as fir_layer  # noqa: E402

_STABLE = (np.array([[0.5, 0.1], [0.0, 0.3]]), np.array([[1.0], [0.5]]), np.array([[1.0, -1.0]]), np.array([[0.2]]))


def _as_2d(value):
    """as_matrix's shape rule, written out: a scalar is 1x1, a 1-D array a column."""
    a = np.asarray(value.toarray() if sp.issparse(value) else value, dtype=float)
    return a.reshape(1, 1) if a.ndim == 0 else (a.reshape(-1, 1) if a.ndim == 1 else a)


def _impulse(Ac, Bc, Cc, Dc, taps):
    out, ab = [Dc], Bc
    for _ in range(taps - 1):
        out.append(Cc @ ab)
        ab = Ac @ ab
    return np.array(out)


@_settings(60)
@given(Ac=good_or(_STABLE[0]), Bc=good_or(_STABLE[1]), Cc=good_or(_STABLE[2]), Dc=good_or(_STABLE[3]),
       n_grid=good_or(512, also=(1, 7)))
def test_analysis_norms(Ac, Bc, Cc, Dc, n_grid):
    """h2_norm against the impulse response's energy, hinf_norm against a refined numpy frequency sweep."""
    h2, error = attempt(lambda: analysis.h2_norm(Ac, Bc, Cc, Dc))
    if error is None:
        g = _impulse(*(_as_2d(m) for m in (Ac, Bc, Cc, Dc)), 400)
        assert h2 == pytest.approx(float(np.sqrt(np.sum(g**2))), rel=1e-8, abs=1e-12)
    hinf, error = attempt(lambda: analysis.hinf_norm(Ac, Bc, Cc, Dc, n_grid=n_grid))
    if error is None and np.isfinite(hinf):
        A, B, C, D = (_as_2d(m) for m in (Ac, Bc, Cc, Dc))
        n = A.shape[0]

        def gain(w):
            return (np.linalg.norm(C @ np.linalg.solve(np.exp(1j * w) * np.eye(n) - A, B) + D, 2) if n else
                    np.linalg.norm(D, 2)) if D.size else 0.0

        grid = np.linspace(0, np.pi, 2001)
        values = [gain(w) for w in grid]
        k = int(np.argmax(values))  # then a fine grid across the grid maximum's two cells
        fine = max(gain(w) for w in np.linspace(grid[max(k - 1, 0)], grid[min(k + 1, 2000)], 2001))
        # exact and certified: at least every grid value, at most rtol (1e-10) above the refined peak
        assert hinf >= max(values) * (1 - 1e-12) - 1e-300
        assert hinf <= max(fine, max(values)) * (1 + 1e-9) + 1e-12


@_settings(60)
@given(A=st.one_of(junk_matrix(), hnp.arrays(np.float64, st.just((3, 3)), elements=st.floats(-2, 2))),
       margin=good_or(0.0, also=(0.1,)))
def test_spectral_radius_and_is_stable(A, margin):
    rho, error = attempt(lambda: analysis.spectral_radius(A))
    entries = np.abs(A.data if sp.issparse(A) else np.asarray(A, dtype=float)) if error is None else None
    if error is None and not ((entries > 1e100) | ((entries > 0) & (entries < 1e-100))).any():
        # (scipy's eigvals misreports entries near the float limits: 1.5e138 for [[1e300]], 6.7e-139 for [[1e-264]])
        M = np.asarray(A.toarray() if sp.issparse(A) else A, dtype=float)
        M = M.reshape(1, 1) if M.ndim == 0 else (M.reshape(-1, 1) if M.ndim == 1 else M)  # as_matrix's rule
        assert rho == pytest.approx(float(max(abs(la.eigvals(M)), default=0.0)), rel=1e-12, abs=1e-300)
        stable, error = attempt(lambda: analysis.is_stable(A, margin=margin))
        if error is None:
            assert stable == (rho < 1.0 - float(margin) - analysis.UNIT_CIRCLE_TOL)


_LQR_SYSTEM = chain(2)


@_settings(40)
@given(system=good_or(_LQR_SYSTEM), controller=good_or(_LQR, also=(StaticController(np.zeros((2, 2))),)),
       method=good_or("auto", also=("spectral", "simulation")), margin=good_or(0.0),
       horizon=good_or(200, also=(10,)), tol=good_or(1e-6), rng=good_or(0, also=(None, np.random.default_rng(3))),
       spectral_limit=good_or(2000, also=(0,)))
def test_check_closed_loop_stability(system, controller, method, margin, horizon, tol, rng, spectral_limit):
    report, error = attempt(lambda: analysis.check_closed_loop_stability(
        system, controller, method=method, margin=margin, horizon=horizon, tol=tol, rng=rng,
        spectral_limit=spectral_limit))
    if error is None:
        # independent verdict: the eigenvalues of A + B2 K (both controllers are static gains u = K x)
        K = np.asarray(controller.to_statespace().D)
        rho = max(abs(np.linalg.eigvals(system.dense("A") + system.dense("B2") @ K)))
        if report.method == "spectral":
            assert report.spectral_radius == pytest.approx(rho, rel=1e-10)
            assert report.stable == (rho < 1.0 - float(margin))
        else:
            assert report.stable == (rho < 0.9)  # chain(2): rho(A) = 0.5 unforced, and the LQR loop decays too


# -- the FIR layer -----------------------------------------------------------------------------------------------------

_fir_arrays = hnp.arrays(np.float64, st.tuples(st.integers(1, 3), st.integers(1, 2), st.integers(1, 2)),
                         elements=st.floats(-3, 3))


@_settings(60)
@given(g=st.one_of(junk(), _fir_arrays), n_grid=good_or(64, also=(1,)))
def test_fir_norms(g, n_grid):
    """fir_h2_norm, fir_l1_norm and fir_hinf_norm against their formulas, evaluated here in plain numpy."""
    h2, error = attempt(lambda: fir_layer.fir_h2_norm(g))
    if error is None:
        a = np.asarray(g, dtype=float)
        assert h2 == pytest.approx(float(np.sqrt((a**2).sum())), rel=1e-12)
    l1, error = attempt(lambda: fir_layer.fir_l1_norm(g))
    if error is None:
        a = np.asarray(g, dtype=float)
        assert l1 == pytest.approx(float(np.abs(a).sum(axis=(0, 2)).max(initial=0.0)), rel=1e-12)
    hinf, error = attempt(lambda: fir_layer.fir_hinf_norm(g, n_grid=n_grid))
    if error is None and np.size(g):
        a = np.asarray(g, dtype=float)
        length = max(2 * int(n_grid), a.shape[0])
        peak = max(np.linalg.norm(sum(a[t] * np.exp(-1j * w * t) for t in range(a.shape[0])), 2)
                   for w in 2 * np.pi * np.arange(length // 2 + 1) / length)
        assert hinf == pytest.approx(float(peak), rel=1e-9, abs=1e-12)


@_settings(50)
@given(a=st.one_of(junk(), _fir_arrays), b=st.one_of(junk(), _fir_arrays, st.just(np.ones((2, 1, 1)))))
def test_fir_product_and_stack_taps(a, b):
    prod, error = attempt(lambda: fir_layer.fir_product(a, b))
    if error is None:
        A, B = (np.asarray(v, dtype=float) for v in (a, b))
        A, B = (M[None] if M.ndim == 2 else M for M in (A, B))  # a matrix is one coefficient
        expected = np.zeros((A.shape[0] + B.shape[0] - 1, A.shape[1], B.shape[2]))
        for i in range(A.shape[0]):
            for j in range(B.shape[0]):
                expected[i + j] += A[i] @ B[j]
        np.testing.assert_allclose(prod, expected, rtol=1e-12, atol=1e-12)
    stacked, error = attempt(lambda: fir_layer.stack_taps(a))
    if error is None:
        A = np.asarray(a, dtype=float)
        np.testing.assert_array_equal(stacked, np.hstack(list(A)) if A.shape[0] else np.zeros((A.shape[1], 0)))


@_settings(50)
@given(A=good_or(np.array([[0.5]]), also=(np.array([[10.0]]),)), B=good_or(np.array([[1.0]])),
       C=good_or(np.array([[2.0]])), D=good_or(np.array([[0.0]])), taps=good_or(4, also=(0, 400)))
def test_markov_parameters(A, B, C, D, taps):
    coef, error = attempt(lambda: fir_layer.markov_parameters(A, B, C, D, taps))
    if error is None:
        a, b, c, d = (_as_2d(m) for m in (A, B, C, D))
        expected = [d] + [c @ np.linalg.matrix_power(a, k - 1) @ b for k in range(1, int(taps))]
        np.testing.assert_allclose(coef, np.array(expected[: int(taps)]).reshape(coef.shape), rtol=1e-12)


@_settings(40)
@given(taps=st.one_of(junk(), st.lists(junk_matrix(), max_size=3), st.just([np.eye(2), 0.5 * np.eye(2)])))
def test_sparse_fir_map(taps):
    fir, error = attempt(lambda: fir_layer.SparseFIRMap(taps))
    if error is None:
        dense = fir.toarray()
        assert dense.ndim == 3 and np.isfinite(dense).all()
        for norm in (fir_layer.fir_h2_norm, fir_layer.fir_l1_norm):  # the sparse path agrees with the dense one
            (a, ea), (b, eb) = attempt(lambda f=norm: f(fir)), attempt(lambda f=norm: f(dense))
            assert type(ea) is type(eb) and (ea is not None or a == pytest.approx(b, rel=1e-12))


# -- persistence: random bytes, junk paths, round trips ----------------------------------------------------------------

from slspy import persistence  # noqa: E402

_SAVED = {}


def _saved_file(kind):
    """Bytes of a real file of each kind (made once), for corruption by the property below."""
    if kind not in _SAVED:
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "f.npz")
            {"result": lambda: slspy.LQR().solve(_PLANT).save(path),
             "controller": lambda: _LQR.save(path),
             "simulation": lambda: slspy.Simulator(system=_PLANT, horizon=3).run().save(path)}[kind]()
            with open(path, "rb") as fh:
                _SAVED[kind] = fh.read()
    return _SAVED[kind]


@st.composite
def damaged_files(draw):
    kind = draw(st.sampled_from(["result", "controller", "simulation"]))
    data = bytearray(_saved_file(kind))
    how = draw(st.sampled_from(["random", "truncate", "flip", "intact"]))
    if how == "random":
        return kind, draw(st.binary(max_size=300))
    if how == "truncate":
        return kind, bytes(data[: draw(st.integers(0, len(data) - 1))])
    if how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= draw(st.integers(1, 255))
    return kind, bytes(data)


def attempt_in_file(data, call):
    """``attempt(call)`` with ``data`` written to ``f.npz`` first; the directory must hold only that file after."""
    def run():
        with open("f.npz", "wb") as fh:
            fh.write(data)
        try:
            return call()
        finally:
            left = sorted(os.listdir("."))
            assert left == ["f.npz"], f"left on disk: {left}"
            os.remove("f.npz")

    return attempt(run)


_LOADERS = {"result": slspy.SynthesisResult.load, "controller": slspy.ControllerModel.load,
            "simulation": slspy.SimulationResult.load}


@_settings(60, shrink=False)
@given(file=damaged_files(), loader=st.sampled_from(["own", "generic", "info"]))
def test_loading_damaged_files(file, loader):
    kind, data = file
    call = {"own": lambda: _LOADERS[kind]("f.npz"), "generic": lambda: persistence.load("f.npz"),
            "info": lambda: persistence.file_info("f.npz")}[loader]
    value, error = attempt_in_file(data, call)
    if error is not None:
        assert isinstance(error, (slspy.DataFileError, slspy.ResourceLimitError)), repr(error)
    elif data == _saved_file(kind) and loader == "own":  # intact: the round trip is exact
        if kind == "controller":
            np.testing.assert_array_equal(value.K, _LQR.K)
        elif kind == "simulation":
            np.testing.assert_array_equal(value.x, slspy.Simulator(system=_PLANT, horizon=3).run().x)
        else:
            np.testing.assert_array_equal(value.values["P"], slspy.LQR().solve(_PLANT).values["P"])


@_settings(40)
@given(path=st.one_of(junk(), st.sampled_from(["", ".", "no/such/folder/r.npz", "r", "r.npz", "r.txt", "\x00"])),
       what=st.sampled_from(["result", "controller", "simulation"]))
def test_save_to_malformed_paths(path, what):
    """save(path) writes exactly one file (its npz_path) or raises a typed error and writes nothing."""
    obj = {"result": slspy.LQR().solve(_PLANT), "controller": _LQR,
           "simulation": slspy.Simulator(system=_PLANT, horizon=3).run()}[what]

    def run():
        written = obj.save(path)
        left = os.listdir(".")
        assert left == [os.path.basename(written)], (written, left)
        loaded = type(obj).load(written) if what != "controller" else slspy.ControllerModel.load(written)
        os.remove(written)
        return loaded

    loaded, error = attempt(run)
    if error is None and what == "controller":
        np.testing.assert_array_equal(loaded.K, _LQR.K)


# -- plotting ----------------------------------------------------------------------------------------------------------

from slspy import plotting  # noqa: E402

_SIM = slspy.Simulator(system=_PLANT, controller=_LQR, noise=GaussianNoise(2, rng=1), horizon=6).run()


def _plot(call):
    import matplotlib.pyplot as plt

    try:
        return call()
    finally:
        plt.close("all")


@_settings(40)
@given(signal=st.one_of(junk_matrix(), st.just(np.arange(6.0).reshape(3, 2))), floor=good_or(1e-12),
       vmin=good_or(None, also=(1e-3,)), vmax=good_or(None, also=(10.0,)), cmap=good_or("viridis"),
       colorbar=good_or(True, also=(False,)), figsize=good_or((3.0, 2.0)), dpi=good_or(50.0),
       path=good_or(None, also=("h.png", "h.pdf", "no/such/h.png")))
def test_heatmap(signal, floor, vmin, vmax, cmap, colorbar, figsize, dpi, path):
    def run():
        fig = _plot(lambda: plotting.heatmap(signal, floor=floor, vmin=vmin, vmax=vmax, cmap=cmap,
                                             colorbar=colorbar, figsize=figsize, dpi=dpi, path=path))
        left = os.listdir(".")
        assert left == ([] if path is None else [os.path.basename(path)]), left
        if path is not None:
            os.remove(path)
        return fig

    fig, error = attempt(run)
    if error is None and isinstance(signal, np.ndarray) and signal.shape == (3, 2) and np.isfinite(signal).all():
        # the picture is log10 max(|s|, floor), one row per signal entry and one column per time step
        image = np.ma.filled(fig.axes[0].images[0].get_array(), np.nan)
        np.testing.assert_allclose(image, np.log10(np.maximum(np.abs(signal), float(floor))).T, rtol=1e-12)


@_settings(40)
@given(result=good_or(_SIM), which=st.sampled_from(["heatmaps", "trajectories", "mpc"]),
       signals=good_or(("x", "u"), also=("x", ("w",))), signal=good_or("x", also=("u",)),
       indices=good_or(None, also=([0], [1, 0])), title=good_or(None, also=("t",)),
       state_constraints=good_or(None, also=([LinearConstraint(np.eye(2), lower=-1, upper=1)],)),
       path=good_or(None, also=("p.png",)))
def test_plot_functions(result, which, signals, signal, indices, title, state_constraints, path):
    def run():
        call = {"heatmaps": lambda: plotting.plot_heatmaps(result, signals, path=path, title=title),
                "trajectories": lambda: plotting.plot_trajectories(result, signal, indices=indices, title=title,
                                                                   path=path),
                "mpc": lambda: plotting.plot_mpc(result, state_constraints=state_constraints, indices=indices,
                                                 path=path, title=title)}[which]
        fig = _plot(call)
        assert os.listdir(".") == ([] if path is None else [path])
        if path is not None:
            os.remove(path)
        return fig

    fig, error = attempt(run)
    if error is None and which == "trajectories":
        lines = fig.axes[0].get_lines()
        data = getattr(result, signal)
        chosen = range(data.shape[1]) if indices is None else indices
        for line, i in zip(lines, chosen):
            np.testing.assert_array_equal(line.get_ydata(), data[:, i])


# -- conformance checks and locality search ------------------------------------------------------------------------

from slspy.testing import check_constraint, check_objective  # noqa: E402


@_settings(40)
@given(obj=st.one_of(junk(), st.sampled_from([_PLANT, _LQR, ZeroNoise(2), S.H2(), S.Bound("u", upper=10.0)])),
       which=st.sampled_from(["system", "controller", "noise", "objective", "constraint"]),
       count=good_or(3, also=(10**13,)))
def test_conformance_checks_on_anything(obj, which, count):
    """A check passes a conforming component and raises ConformanceError (or a typed argument error) otherwise."""
    call = {"system": lambda: check_system(obj, n_steps=count),
            "controller": lambda: check_controller(obj, n_steps=count),
            "noise": lambda: check_noise(obj, horizon=count), "objective": lambda: check_objective(obj, horizon=count),
            "constraint": lambda: check_constraint(obj, horizon=count)}[which]
    _, error = attempt(lambda: quietly(call))
    conforming = {"system": LTISystem, "controller": slspy.ControllerModel, "noise": NoiseModel,
                  "objective": S.H2, "constraint": S.Bound}[which]
    if error is None:
        assert isinstance(obj, conforming)
    elif isinstance(obj, conforming) and isinstance(count, int) and count == 3:
        raise AssertionError(f"check_{which} refused a conforming {obj!r}: {error}")


@_settings(30)
@given(system=good_or(chain(4)), horizon=good_or(4, also=(1, 10**13)), comm_speed=good_or(1.0, also=(2.0,)),
       act_delay=good_or(0.0, also=(1.0,)), d_max=good_or(None, also=(1, 3)), graph=good_or(None))
def test_locality_feasibility(system, horizon, comm_speed, act_delay, d_max, graph):
    found, error = attempt(lambda: S.locality_feasibility(system, horizon=horizon, comm_speed=comm_speed,
                                                          act_delay=act_delay, d_max=d_max, graph=graph))
    if error is None:
        # independent: SLS with that locality solves, and with one less it is infeasible
        loc = dict(comm_speed=float(comm_speed), act_delay=float(act_delay))
        result, err = attempt(lambda: quietly(lambda: (S.SLS(horizon=int(horizon)) + S.H2()
                                                       + S.Locality(d=found.d, **loc)).solve(system)))
        assert err is None, err
        assert_sls_result_is_achievable(system, result)
        if found.d > 1:
            _, err = attempt(lambda: quietly(lambda: (S.SLS(horizon=int(horizon)) + S.H2()
                                                      + S.Locality(d=found.d - 1, **loc)).solve(system)))
            assert isinstance(err, slspy.InfeasibleError), err


@_settings(40)
@given(adjacency=good_or(np.eye(3) + np.eye(3, k=1)), B2=good_or(np.eye(3)[:, :1]), horizon=good_or(3, also=(10**13,)),
       d=good_or(2), comm_speed=good_or(1.0), act_delay=good_or(0.0))
def test_locality_patterns(adjacency, B2, horizon, d, comm_speed, act_delay):
    patterns, error = attempt(lambda: S.locality_patterns(adjacency, B2, horizon=horizon, d=d, comm_speed=comm_speed,
                                                          act_delay=act_delay))
    if error is None:
        px, pu = patterns
        assert len(px) == len(pu) == int(horizon)
        C = _as_2d(adjacency) != 0
        L = np.linalg.matrix_power(C.astype(int), int(d) - 1) > 0
        for x, u in zip(px, pu):
            assert not (x.toarray() & ~L).any()  # inside the locality pattern C^(d-1)
            Bt = _as_2d(B2).T != 0
            np.testing.assert_array_equal(u.toarray(), Bt.astype(int) @ x.toarray().astype(int) > 0)


# -- results, noise sampling, python-control interop, composite SLS objectives ----------------------------------------

from slspy.mpc import MPCResult  # noqa: E402
from slspy.noise import concatenate  # noqa: E402
from slspy.simulation import SimulationResult  # noqa: E402


@_settings(40)
@given(x=good_or(np.zeros((3, 2))), u=good_or(np.zeros((3, 1))), metadata=good_or({}, also=({"dt": 0.1},)))
def test_simulation_result_constructor(x, u, metadata):
    result, error = attempt(lambda: SimulationResult(x=x, y=np.zeros((3, 2)), z=np.zeros((3, 1)), u=u,
                                                     w=np.zeros((3, 1)), metadata=metadata))
    if error is None:
        np.testing.assert_array_equal(result.x, np.asarray(x, dtype=float))
        assert result.horizon == 3 and not result.x.flags.writeable


@_settings(40)
@given(u=good_or(np.zeros(1)), objective_value=good_or(0.5), x_pred=good_or(np.zeros((3, 2))),
       u_pred=good_or(np.zeros((2, 1))))
def test_mpc_result_constructor(u, objective_value, x_pred, u_pred):
    result, error = attempt(lambda: MPCResult(u=u, objective_value=objective_value, x_pred=x_pred, u_pred=u_pred,
                                              status="optimal", iterations=1, solve_time=0.0))
    if error is None:
        assert result.u.shape == (result.u_pred.shape[1],) and result.x_pred.shape[0] == result.u_pred.shape[0] + 1
        assert isinstance(result.objective_value, float)


@_settings(40)
@given(status=good_or("optimal"), objective_value=good_or(1.0), controller=good_or(_LQR), maps=good_or({}),
       build_time=good_or(0.0), solve_time=good_or(0.0))
def test_synthesis_result_constructor(status, objective_value, controller, maps, build_time, solve_time):
    result, error = attempt(lambda: slspy.SynthesisResult(status=status, objective_value=objective_value,
                                                          controller=controller, maps=maps, build_time=build_time,
                                                          solve_time=solve_time, solver="x"))
    if error is None:
        assert isinstance(result.controller, slspy.ControllerModel) and isinstance(result.objective_value, float)


@_settings(40)
@given(horizon=good_or(5, also=(0,)), model=st.sampled_from(["gaussian", "fixed", "concatenated"]),
       other=good_or(ZeroNoise(1)))
def test_noise_generate_and_concatenate(horizon, model, other):
    def run():
        noise = {"gaussian": lambda: GaussianNoise(2, rng=0),
                 "fixed": lambda: FixedNoise(np.arange(10.0).reshape(5, 2)),
                 "concatenated": lambda: concatenate(GaussianNoise(1, rng=0), other)}[model]()
        return noise, noise.generate(horizon)

    value, error = attempt(run)
    if error is None:
        noise, block = value
        assert block.shape == (int(horizon), noise.n_w) and np.isfinite(block).all()
        if model == "fixed":
            np.testing.assert_array_equal(block, np.arange(10.0).reshape(5, 2)[: int(horizon)])
        if model == "concatenated":  # its first column is the first model's own sample
            np.testing.assert_array_equal(block[:, :1], GaussianNoise(1, rng=0).generate(int(horizon)))


@_settings(30)
@given(nmeas=good_or(2), ncon=good_or(2), state_feedback=good_or(False, also=(True,)), x0=good_or(None))
def test_lti_system_from_control(nmeas, ncon, state_feedback, x0):
    plant = _PLANT.to_control()
    system, error = attempt(lambda: LTISystem.from_control(plant, nmeas=nmeas, ncon=ncon,
                                                           state_feedback=state_feedback, x0=x0))
    if error is None:
        # python-control's matrices, split by the counts: A and B2 come back unchanged
        np.testing.assert_allclose(system.dense("A"), np.asarray(plant.A))
        B = np.asarray(plant.B)
        np.testing.assert_allclose(system.dense("B2"), B[:, B.shape[1] - int(ncon):])


@_settings(30)
@given(alpha=good_or(2.0, also=(0.5,)), value=good_or(None, also=(3.0,)))
def test_weighted_and_custom_objectives(alpha, value):
    """Weighted(H2, alpha) has alpha times H2's optimal value; Custom(f) with f returning a constant adds it."""
    def build():
        custom = S.Custom(lambda phi, h: h if value is None else h + value)
        return (S.SLS(horizon=3) + S.Weighted(S.H2(), alpha) + custom).solve(_SF)

    import cvxpy as cp

    try:
        cp.Variable() + value if value is not None else None
    except Exception:  # the user's function itself would raise (h + "x" in cvxpy): not slspy's error to type
        return
    inaccurate = []

    def build_recorded():
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always", SLSpyWarning)
            out = build()
        inaccurate.extend(w for w in record if issubclass(w.category, slspy.InaccurateSolutionWarning))
        return out

    result, error = attempt(build_recorded)
    if error is None and not inaccurate:  # (a weight like 5.6e15 is solved inaccurately, and says so)
        base = (S.SLS(horizon=3) + S.H2()).solve(_SF).objective_value
        constant = 0.0 if value is None else np.asarray(value, dtype=float).item()
        assert result.objective_value == pytest.approx(float(alpha) * base + constant, rel=1e-5, abs=1e-7)
        d = _SF.dense
        assert sf_residual(d("A"), d("B2"), np.asarray(result.maps["x"]), np.asarray(result.maps["u"])) < 1e-6
