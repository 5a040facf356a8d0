"""The Simulator conceptual component."""

from __future__ import annotations

import contextlib
import numbers
import threading
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy import _validation
from slspy._validation import as_count, as_positive_float, format_bytes, to_dense
from slspy.controllers.base import ControllerModel
from slspy.exceptions import (
    ConvergenceError,
    DimensionError,
    DivergenceError,
    DivergenceWarning,
    InvalidTypeError,
    InvalidValueError,
    NotSupportedError,
    ResourceLimitError,
)
from slspy.noise.base import NoiseModel, check_noise_block
from slspy.noise.models import ZeroNoise
from slspy.simulation.result import SimulationResult
from slspy.systems.base import SystemModel, _check_step_output, check_dimensions

__all__ = ["Simulator"]

_ON_DIVERGENCE = ("warn", "raise", "ignore")
_BYTES = np.dtype(float).itemsize


def _declared_count(component: Any, kind: str, attribute: str) -> int:
    """A declared dimension (``n_states``, ...) of a user component, as a count; typed errors otherwise."""
    name = type(component).__name__
    try:
        value = getattr(component, attribute)
    except AttributeError:
        raise InvalidValueError(
            f"{kind} {name} does not declare {attribute}; set self.{attribute} (a non-negative integer) in its "
            "__init__."
        ) from None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise InvalidTypeError(f"{kind} {name} declares {attribute}={value!r}; it must be a non-negative integer.")
    if value < 0:
        raise InvalidValueError(f"{kind} {name} declares {attribute}={value!r}; it must be a non-negative integer.")
    return int(value)


def _as_signal(value: Any, *, owner: Any, source: str, signal: str, size: int, t: int) -> np.ndarray:
    """What a user component returned for ``signal`` at step ``t``, as a float vector of length ``size``.

    Real numbers only (a complex, boolean, string or ragged value is an
    InvalidTypeError, never numpy's ComplexWarning or broadcast error); a wrong
    length is a DimensionError naming the component, the signal and the step.
    """
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value
    else:
        try:
            arr = np.asarray(value)
            if arr.dtype.kind not in "fiu":
                raise TypeError(f"its dtype is {arr.dtype}")
            arr = arr.astype(float, copy=False)
        except (TypeError, ValueError) as exc:
            raise InvalidTypeError(
                f"{type(owner).__name__}.{source} returned {signal} that is not a real vector at step {t} "
                f"({exc}); it must return a float array of shape ({size},)."
            ) from None
    if arr.shape != (size,):
        if isinstance(owner, SystemModel):
            return _check_step_output(owner, signal, arr, size, step=t)  # the systems' own message (it raises)
        raise DimensionError(
            f"{type(owner).__name__}.{source} returned {signal} of shape {arr.shape}; expected ({size},) (at "
            f"step {t})."
        )
    return arr


# One lock per component object (system, controller, noise) taking part in a run: runs that share a component
# are serialized (run() resets it and steps its state), runs with distinct components proceed in parallel.
_REGISTRY_LOCK = threading.Lock()
_COMPONENT_LOCKS: dict[int, list] = {}  # id(component) -> [RLock, number of runs holding or waiting for it]


@contextlib.contextmanager
def _exclusive(components: tuple) -> Any:
    """Hold the locks of ``components`` (distinct objects, in id order: no deadlock) for one run."""
    keys = sorted({id(c) for c in components if c is not None})
    with _REGISTRY_LOCK:
        entries = [_COMPONENT_LOCKS.setdefault(k, [threading.RLock(), 0]) for k in keys]
        for entry in entries:
            entry[1] += 1
    acquired = []
    try:
        for entry in entries:
            entry[0].acquire()
            acquired.append(entry)
        yield
    finally:
        for entry in reversed(acquired):
            entry[0].release()
        with _REGISTRY_LOCK:
            for key, entry in zip(keys, entries):
                entry[1] -= 1
                if entry[1] == 0:
                    del _COMPONENT_LOCKS[key]


def _feedthrough_matrix(value: Any, *, owner: Any, attribute: str, shape: tuple[int, int]) -> Any:
    """A declared feed-through (``K0`` of a controller, ``D22`` of a system), checked: real, finite, ``shape``.

    A scipy.sparse matrix stays sparse (CSR; a large localized plant's ``D22`` is never densified here).
    """
    name = type(owner).__name__
    try:
        arr = sp.csr_array(value) if sp.issparse(value) else np.asarray(value)
        if arr.dtype.kind not in "fiu":
            raise TypeError(f"its dtype is {arr.dtype}")
        arr = arr.astype(float, copy=False)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(
            f"{name}.{attribute} is not a real matrix ({exc}); it must be a float array of shape {shape} "
            "(or None when it is unknown)."
        ) from None
    if arr.shape != shape:
        raise DimensionError(
            f"{name}.{attribute} has shape {arr.shape}; expected {shape} (n_inputs x n_outputs for a controller's "
            "feedthrough, n_outputs x n_inputs for a system's input_feedthrough). Fix it, or return None."
        )
    if not np.isfinite(arr.data if sp.issparse(arr) else arr).all():
        raise InvalidValueError(f"{name}.{attribute} has NaN or infinite entries; every entry must be finite.")
    return arr


def _sampling_time(system: Any) -> float | None:
    """The system's ``dt`` when it is a positive finite number (kept in the history's metadata)."""
    dt = getattr(system, "dt", None)
    if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, numbers.Real):
        return None
    dt = float(dt)
    return dt if np.isfinite(dt) and dt > 0 else None


def _initial_state(system: SystemModel, x0: Any, n_states: int) -> np.ndarray:
    """``x0`` as a read-only float vector of length ``n_states``: real and finite, typed errors otherwise."""
    if isinstance(x0, (str, bytes)) or isinstance(x0, (bool, np.bool_)):
        raise InvalidTypeError(f"x0 must be a real vector of length {n_states} (the system's n_states); got {x0!r}.")
    try:
        arr = np.asarray(x0)
    except ValueError:  # a ragged nested list
        raise DimensionError(f"x0 must be a vector of length {n_states}; got a ragged sequence.") from None
    if arr.dtype.kind not in "fiu":
        raise InvalidTypeError(
            f"x0 must be a real vector of length {n_states} (the system's n_states); got entries of dtype "
            f"{arr.dtype}. Pass a float array."
        )
    if arr.ndim == 2 and 1 in arr.shape:  # a column or row vector, as python-control accepts
        arr = arr.reshape(-1)
    if arr.shape != (n_states,):
        raise DimensionError(
            f"x0 must have shape ({n_states},) (the n_states of {type(system).__name__}); got shape {arr.shape}."
        )
    arr = np.array(arr, dtype=float)
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.isfinite(arr))[:5].tolist()
        raise InvalidValueError(f"x0 has NaN or infinite entries (at {bad}); every entry must be finite.")
    arr.flags.writeable = False
    return arr


def _with_initial_state(system: SystemModel, x0: np.ndarray) -> SystemModel:
    """A copy of ``system`` that starts from ``x0`` (the plant itself is never changed)."""
    copy = getattr(system, "with_matrices", None)
    if not callable(copy):
        raise NotSupportedError(
            f"x0= needs a system that can copy itself with another initial state (LTISystem.with_matrices(x0=...)); "
            f"{type(system).__name__} cannot. Set its initial condition in its reset() instead, or pass an LTISystem."
        )
    run_system = copy(x0=x0)
    if not isinstance(run_system, SystemModel) or run_system.n_states != system.n_states:
        raise NotSupportedError(
            f"{type(system).__name__}.with_matrices(x0=...) did not return a SystemModel with "
            f"{system.n_states} states; x0= cannot be used with this system."
        )
    return run_system


class Simulator:
    """Closed-loop simulation: system + controller + noise -> history.

    Each time step ``t`` the simulator

    1. takes ``w[t]`` from the noise model;
    2. settles the loop ``y[t] = system(u[t], w[t])``, ``u[t] = controller(y[t])``.
       When the system declares ``D22`` (``input_feedthrough``) and the
       controller declares ``K0`` (``feedthrough``), it solves
       ``(I - K0 D22) u = ...`` exactly; when ``D22 = 0`` one pass is exact; otherwise it
       iterates until ``||u_k - u_{k-1}|| <= loop_tolerance * (1 + ||u_k||)``
       and raises :class:`~slspy.ConvergenceError` after
       ``max_loop_iterations``;
    3. records ``x[t], y[t], z[t], u[t], w[t]``, then calls
       ``controller.update(y, u)`` and ``system.step(u, w)``.

    ``run`` resets the system and the controller first, so runs are independent.
    A subclass may override :meth:`settle_loop` to change step 2 (the plant
    being stepped is :attr:`run_system`, which differs from :attr:`system` when
    ``x0`` is given).

    Parameters
    ----------
    system : SystemModel
    controller : ControllerModel, optional
        ``None`` simulates the open loop (``u = 0``).
    noise : NoiseModel, optional
        ``None`` is zero noise.
    horizon : int
        Number of time steps (a non-negative integer; 0 gives an empty history).
    loop_tolerance : float, default 1e-12
    max_loop_iterations : int, default 200
    on_divergence : {"warn", "raise", "ignore"}, default "warn"
        What to do when a signal becomes non-finite (inf or NaN; an unstable
        closed loop overflows float64 after a few hundred steps). The run
        always stops at the first step ``k`` where ``x[k]``, ``y[k]``,
        ``z[k]`` or ``u[k]`` has a non-finite entry (at ``k = 0`` nothing can
        have overflowed yet, so that is an :class:`~slspy.InvalidValueError`
        naming the component instead), and the history keeps its
        shape ``(horizon, dim)``: rows ``t < k`` hold the simulated values,
        rows ``t >= k`` of ``x, y, z, u`` are NaN (``w`` keeps the whole noise
        realization), and ``result.metadata`` gets ``diverged_at`` (``k``) and
        ``diverged_signals``. ``"warn"`` also issues a
        :class:`~slspy.exceptions.DivergenceWarning` naming the step and the
        signals, ``"raise"`` raises :class:`~slspy.exceptions.DivergenceError`
        instead (its ``result`` attribute holds that history), ``"ignore"``
        says nothing. No numpy ``RuntimeWarning`` is ever issued.
    memory_limit : float, optional
        Bytes the history may use; by default the memory available now.
    x0 : array_like, shape ``(n_states,)``, optional
        The initial state of every run, overriding the plant's own (``LTISystem(x0=...)``).
        The plant is not changed: the runs step a copy,
        ``system.with_matrices(x0=x0)``, made when the simulator is built
        (:attr:`system` stays the plant you passed; the copy is
        :attr:`run_system`). It must be real, finite and of length
        ``system.n_states`` (:class:`~slspy.InvalidTypeError`,
        :class:`~slspy.InvalidValueError`, :class:`~slspy.DimensionError`),
        and the system must be able to copy itself with another initial state
        (an :class:`~slspy.LTISystem`; :class:`~slspy.NotSupportedError`
        otherwise: set the initial condition in such a system's ``reset()``).
        ``None`` (the default) runs from the plant's own initial condition.

    Raises
    ------
    ResourceLimitError
        When the history would not fit in memory. The estimate is
        ``2 * 8 * horizon * (n_x + n_y + n_z + n_u + n_w)`` bytes: the working
        arrays and the read-only copies of :class:`SimulationResult` exist at
        the same time at the end of a run (the controllers' internal buffers do
        not grow with the horizon). It is checked when the simulator is built
        and again before each run, and the message gives the longest horizon
        that fits.

    See Also
    --------
    SimulationResult : what :meth:`run` returns.
    slspy.noise.NoiseModel : the disturbance it draws.
    slspy.plotting.plot_trajectories : plots a run.

    Notes
    -----
    Everything a user component returns is checked at the boundary, at the
    step where it happens: noise samples (real, finite, shape ``(n_w,)``; see
    :func:`slspy.noise.base.check_noise_block`), the state, ``y`` and ``z`` of
    the system and ``u`` of the controller (real vectors of the declared
    lengths). A bad value raises :class:`~slspy.InvalidValueError` or
    :class:`~slspy.DimensionError` naming the component, the signal and the
    step.

    The declared feed-throughs (the controller's ``feedthrough``, the system's
    ``input_feedthrough``) are checked when a run starts: real, finite, of
    shape ``(n_inputs, n_outputs)`` and ``(n_outputs, n_inputs)``.

    The history's ``metadata["dt"]`` is the system's ``dt`` when it has one (an
    :class:`~slspy.LTISystem` built with ``dt=0.1``), so
    :meth:`SimulationResult.to_control` gets the plant's time axis.

    Threads: runs that share a component (the same system, controller or noise
    object) take turns, each from a fresh ``reset()``, so they give the serial
    histories; runs with distinct components run in parallel.

    Examples
    --------
    >>> import numpy as np, slspy
    >>> from slspy.noise import ImpulseNoise
    >>> plant = slspy.LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]])
    >>> result = slspy.Simulator(system=plant, noise=ImpulseNoise(n_w=1, index=0), horizon=4).run()
    >>> result.x[:, 0].tolist()
    [0.0, 1.0, 0.5, 0.25]
    >>> slspy.Simulator(system=plant, horizon=3, x0=[2.0]).run().x[:, 0].tolist()
    [2.0, 1.0, 0.5]
    """

    def __init__(
        self,
        *,
        system: SystemModel,
        controller: ControllerModel | None = None,
        noise: NoiseModel | None = None,
        horizon: int,
        loop_tolerance: float = 1e-12,
        max_loop_iterations: int = 200,
        on_divergence: str = "warn",
        memory_limit: float | None = None,
        x0: Any = None,
    ) -> None:
        if not isinstance(system, SystemModel):
            raise InvalidValueError(f"system must be a SystemModel; got {type(system).__name__}.")
        dims = check_dimensions(system)  # a typed error naming a missing or malformed n_* attribute
        if controller is not None and not isinstance(controller, ControllerModel):
            raise InvalidValueError(f"controller must be a ControllerModel or None; got {type(controller).__name__}.")
        if noise is None:
            noise = ZeroNoise(dims["n_disturbances"])
        if not isinstance(noise, NoiseModel):
            raise InvalidValueError(f"noise must be a NoiseModel or None; got {type(noise).__name__}.")
        n_w = _declared_count(noise, "noise model", "n_w")
        if n_w != dims["n_disturbances"]:
            raise DimensionError(
                f"the noise produces w of length {n_w} but the system takes "
                f"{dims['n_disturbances']} disturbances (n_disturbances)."
            )
        if controller is not None:
            n_y = _declared_count(controller, "controller", "n_measurements")
            n_u = _declared_count(controller, "controller", "n_controls")
            if n_y != dims["n_outputs"]:
                raise DimensionError(
                    f"the controller reads {n_y} measurements but the system "
                    f"produces {dims['n_outputs']} (n_outputs)."
                )
            if n_u != dims["n_inputs"]:
                raise DimensionError(
                    f"the controller produces {n_u} controls but the system "
                    f"takes {dims['n_inputs']} (n_inputs)."
                )
        if not isinstance(on_divergence, str):
            raise InvalidTypeError(f"on_divergence must be one of {_ON_DIVERGENCE}; got {on_divergence!r}.")
        if on_divergence not in _ON_DIVERGENCE:
            raise InvalidValueError(f"on_divergence must be one of {_ON_DIVERGENCE}; got {on_divergence!r}.")
        if memory_limit is not None:
            if isinstance(memory_limit, (bool, np.bool_)) or not isinstance(memory_limit, numbers.Real):
                raise InvalidTypeError(f"memory_limit must be a positive number of bytes; got {memory_limit!r}.")
            if not memory_limit > 0:
                raise InvalidValueError(f"memory_limit must be a positive number of bytes; got {memory_limit!r}.")
            memory_limit = float(memory_limit)
        self.system = system
        self.controller = controller
        self.noise = noise
        self.horizon = as_count(horizon, "horizon")
        self.loop_tolerance = as_positive_float(loop_tolerance, "loop_tolerance")
        self.max_loop_iterations = as_count(max_loop_iterations, "max_loop_iterations", minimum=1)
        self.on_divergence = on_divergence
        self.memory_limit = memory_limit
        self.x0 = None if x0 is None else _initial_state(system, x0, dims["n_states"])
        #: The system the runs step: :attr:`system` itself, or its copy with the initial state ``x0``.
        self.run_system = system if self.x0 is None else _with_initial_state(system, self.x0)
        self._check_memory()

    # -- memory ---------------------------------------------------------------------
    def _step_bytes(self) -> int:
        s = self.system
        width = s.n_states + s.n_outputs + s.n_regulated + s.n_inputs + s.n_disturbances
        return 2 * _BYTES * width

    def memory_estimate(self) -> int:
        """Bytes a run of ``horizon`` steps needs for its history (see the class docstring)."""
        return self.horizon * self._step_bytes()

    def _check_memory(self) -> None:
        budget = self.memory_limit if self.memory_limit is not None else _validation.available_memory()
        need = self.memory_estimate()
        if need <= budget:
            return
        per_step = self._step_bytes()
        fits = int(budget // per_step)
        source = "memory_limit" if self.memory_limit is not None else "available memory"
        advice = (f"the longest horizon that fits is {fits} ({per_step} bytes per step); simulate in shorter runs "
                  "or free memory." if fits else
                  f"not even one step fits ({per_step} bytes per step): the system's dimensions are far too large.")
        raise ResourceLimitError(
            f"a simulation of horizon={self.horizon} needs {format_bytes(need)} ({need} bytes) for its history "
            f"but only {format_bytes(budget)} ({int(budget)} bytes, {source}) is available; {advice}"
        )

    # -- the run ----------------------------------------------------------------------
    def run(self) -> SimulationResult:
        """Simulate ``horizon`` steps and return the history.

        Raises
        ------
        InvalidValueError, DimensionError
            A component returned a bad value (named, with the step).
        ConvergenceError
            The algebraic loop did not settle.
        DivergenceError
            A signal became non-finite and ``on_divergence="raise"``.
        ResourceLimitError
            The history does not fit in memory.
        """
        self._check_memory()
        with _exclusive((self.run_system, self.controller, self.noise)):
            return self._run()

    def _run(self) -> SimulationResult:
        sys_, ctrl, T = self.run_system, self.controller, self.horizon
        n_x, n_y, n_z, n_u = sys_.n_states, sys_.n_outputs, sys_.n_regulated, sys_.n_inputs
        w_all = check_noise_block(self.noise, self.noise.generate(T), T)
        sys_.reset()
        if ctrl is not None:
            ctrl.reset()
        # one buffer for x | y | z | u, so that one isfinite per step checks every signal
        cut = np.cumsum([0, n_x, n_y, n_z, n_u])
        hist = np.zeros((T, cut[-1]))
        x, y, z, u = (hist[:, cut[i]:cut[i + 1]] for i in range(4))
        loop = self._loop_solver()
        diverged = None
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # divergence is reported, not warned
            for t in range(T):
                w = w_all[t]
                x[t] = _as_signal(sys_.state, owner=sys_, source="state", signal="state", size=n_x, t=t)
                ut, yt = loop(w, t)  # a non-finite state passes through the loop to the check below
                zt = self._regulated(ut, w, t)
                y[t], u[t], z[t] = yt, ut, zt
                if not np.isfinite(hist[t]).all():
                    diverged = t
                    break
                if ctrl is not None:
                    ctrl.update(yt, ut)
                sys_.step(ut, w)
        if diverged is None:
            return SimulationResult(x=x, y=y, z=z, u=u, w=w_all, metadata=self._metadata())
        return self._diverged(hist, (x, y, z, u), w_all, diverged)

    def _metadata(self, **extra: Any) -> dict[str, Any]:
        """``dt`` of the system when it has one (so ``result.to_control()`` has the plant's time axis)."""
        dt = _sampling_time(self.system)
        return ({} if dt is None else {"dt": dt}) | extra

    def _diverged(self, hist: np.ndarray, signals: tuple, w_all: np.ndarray, k: int) -> SimulationResult:
        names = [n for n, s in zip("xyzu", signals) if not np.isfinite(s[k]).all()]
        entries = {n: np.flatnonzero(~np.isfinite(s[k]))[:5].tolist() for n, s in zip("xyzu", signals) if n in names}
        if k == 0:
            # nothing can have overflowed at the first step (finite noise, a fresh reset): a component is broken
            owner = self.controller if names == ["u"] else self.run_system
            raise InvalidValueError(
                f"{type(owner).__name__} returned non-finite values at step 0 ({', '.join(names)}: entries "
                f"{[entries[n] for n in names]}) from a finite initial state and finite noise; check its initial "
                "condition and its outputs."
            )
        hist[k:] = np.nan
        x, y, z, u = signals
        result = SimulationResult(x=x, y=y, z=z, u=u, w=w_all,
                                  metadata=self._metadata(diverged_at=k, diverged_signals=names))
        where = "; ".join(f"{n}[{k}] at entries {e}" for n, e in entries.items())
        text = (
            f"the simulation diverged at step {k} of {self.horizon}: {', '.join(names)} became non-finite "
            f"(inf or NaN: {where}); the closed loop is probably unstable."
        )
        if self.on_divergence == "raise":
            err = DivergenceError(text + " Check the controller, or use on_divergence='warn' to get the history "
                                         "up to that step.")
            err.result = result
            raise err
        if self.on_divergence == "warn":
            warnings.warn(text + f" Rows {k} onwards of x, y, z, u are NaN (on_divergence='ignore' silences this).",
                          DivergenceWarning, stacklevel=4)  # run -> _run -> _diverged
        return result

    def _regulated(self, ut: np.ndarray, w: np.ndarray, t: int) -> np.ndarray:
        system = self.run_system
        out = system.outputs(ut, w)
        if not isinstance(out, (tuple, list)) or len(out) != 2:
            raise InvalidValueError(
                f"{type(system).__name__}.outputs must return a pair (y, z); got {type(out).__name__} at "
                f"step {t}."
            )
        return _as_signal(out[1], owner=system, source="outputs", signal="z", size=system.n_regulated, t=t)

    # -- the algebraic loop ---------------------------------------------------------
    def _loop_solver(self):
        sys_, ctrl = self.run_system, self.controller
        n_u = sys_.n_inputs
        zero_u = np.zeros(n_u)
        if ctrl is None:
            return lambda w, t: (zero_u, self._measure(zero_u, w, t))
        n_y = sys_.n_outputs
        d22 = sys_.input_feedthrough
        if d22 is not None:
            d22 = _feedthrough_matrix(d22, owner=sys_, attribute="input_feedthrough", shape=(n_y, n_u))
            if not (d22.count_nonzero() if sp.issparse(d22) else np.any(d22)):
                return self._one_pass
        k0 = ctrl.feedthrough
        if d22 is not None and k0 is not None:
            k0 = to_dense(_feedthrough_matrix(k0, owner=ctrl, attribute="feedthrough", shape=(n_u, n_y)))
            m = np.eye(n_u) - k0 @ to_dense(d22)
            try:
                lu = np.linalg.inv(m) if n_u else m
            except np.linalg.LinAlgError:
                raise ConvergenceError(
                    "the algebraic loop is ill-posed: I - K0 D22 is singular (controller "
                    "feed-through times plant feed-through has an eigenvalue 1)."
                ) from None

            def exact(w, t):
                y0 = self._measure(zero_u, w, t)
                c = self._control(np.zeros_like(y0), t, strict=t == 0)  # a broken controller is named at step 0
                ut = lu @ (k0 @ y0 + c)
                return ut, self._measure(ut, w, t)

            return exact
        return self.settle_loop

    def _one_pass(self, w, t):
        yt = self._measure(np.zeros(self.run_system.n_inputs), w, t)
        return self._control(yt, t, strict=t == 0), yt

    def settle_loop(self, w: np.ndarray, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Fixed-point iteration for a nonlinear or undeclared loop; returns ``(u, y)``."""
        ut = np.zeros(self.run_system.n_inputs)
        with np.errstate(over="ignore", invalid="ignore"):  # divergence is reported below, not warned
            for k in range(self.max_loop_iterations):
                yt = self._measure(ut, w, t)
                if k == 0 and not np.isfinite(yt).all():
                    return self._control(yt, t, strict=False), yt  # the state itself diverged: run() reports it
                new = self._control(yt, t, strict=t == 0 and k == 0)
                if k == 0 and not np.isfinite(new).all():
                    return new, yt  # the controller's own output overflowed (its state diverged): run() reports it
                step = np.linalg.norm(new - ut)
                if not (np.all(np.isfinite(new)) and np.isfinite(step)):
                    break  # a diverging iteration is never reported as converged
                if step <= self.loop_tolerance * (1.0 + np.linalg.norm(new)):
                    return new, self._measure(new, w, t)
                ut = new
        raise ConvergenceError(
            f"the algebraic loop y[t] <-> u[t] did not converge at t={t} within "
            f"{self.max_loop_iterations} iterations (tolerance {self.loop_tolerance:g}); declare "
            "input_feedthrough/feedthrough for an exact linear solve, or raise max_loop_iterations."
        )

    def _measure(self, u, w, t=None):
        system = self.run_system
        return _as_signal(system.measure(u, w), owner=system, source="measure", signal="y", size=system.n_outputs,
                          t=t)

    def _control(self, y, t=None, *, strict=True):
        u = _as_signal(self.controller.output(y), owner=self.controller, source="output", signal="u",
                       size=self.run_system.n_inputs, t=t)
        if strict and not np.all(np.isfinite(u)) and np.all(np.isfinite(y)):
            # At the first step nothing can have overflowed yet: a controller that makes NaN/inf out of a
            # finite measurement is broken. Later, a non-finite u is a divergence and run() reports it.
            raise InvalidValueError(
                f"{type(self.controller).__name__}.output returned non-finite values for a finite measurement "
                f"at step {t}."
            )
        return u
