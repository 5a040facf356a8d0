"""The conformance checks behind :mod:`slspy.testing`."""

from __future__ import annotations

import numbers
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, check_memory
from slspy.controllers.base import ControllerModel
from slspy.exceptions import ConformanceError
from slspy.noise.base import NoiseModel
from slspy.systems.base import SystemModel

__all__ = ["check_system", "check_controller", "check_noise"]

_SEED = 20240601  # fixed, so a check is reproducible


class _Checker:
    """Runs named checks on one component and turns failures into ConformanceError."""

    def __init__(self, obj: Any, kind: str) -> None:
        self.obj = obj
        self.label = f"{kind} {type(obj).__name__}"

    def fail(self, check: str, detail: str) -> None:
        raise ConformanceError(f"{self.label} failed check '{check}': {detail}")

    def call(self, check: str, what: str, fn: Callable[[], Any]) -> Any:
        """Call ``fn``; an exception from the component becomes a ConformanceError."""
        try:
            return fn()
        except ConformanceError:
            raise
        except Exception as exc:  # the component's own error: report which call raised it
            raise ConformanceError(
                f"{self.label} failed check '{check}': {what} raised {type(exc).__name__}: {exc}"
            ) from exc

    def count(self, name: str) -> int:
        value = getattr(self.obj, name, None)
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
            self.fail("dimensions", f"{name} must be a non-negative int; got {value!r}.")
        return int(value)

    def vector(self, check: str, what: str, value: Any, size: int) -> np.ndarray:
        if sp.issparse(value):
            self.fail(check, f"{what} returned a sparse matrix; return a 1-D ndarray of length {size}.")
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            self.fail(check, f"{what} returned {type(value).__name__}, not a numeric vector.")
        if arr.shape != (size,):
            self.fail(check, f"{what} returned shape {arr.shape}; the declared dimension says ({size},).")
        if not np.all(np.isfinite(arr)):
            self.fail(check, f"{what} returned NaN or infinite entries.")
        return arr.copy()

    def same(self, check: str, first: Any, second: Any, detail: str) -> None:
        if not np.array_equal(np.asarray(first), np.asarray(second)):
            self.fail(check, detail)


def _frozen(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(a.copy() for a in arrays)


def check_system(obj: Any, *, n_steps: int = 5) -> None:
    """Check that ``obj`` honours the :class:`~slspy.SystemModel` contract.

    Checked: it is a SystemModel; ``n_states, n_inputs, n_disturbances,
    n_outputs, n_regulated`` are non-negative ints matching the shapes that
    ``state`` and ``outputs`` return; ``state_feedback`` is a bool and, when
    True, ``y`` is the state; outputs are finite; ``outputs`` does not change
    the state and gives the same answer twice; ``step`` and ``outputs`` do not
    modify the arrays passed in; ``reset`` restores the start (a run of
    ``n_steps`` with random inputs from a fixed rng, ``reset``, the same run
    again: identical); a declared ``input_feedthrough`` has shape
    ``(n_outputs, n_inputs)`` and matches ``y(u) - y(0)``.

    Parameters
    ----------
    obj : SystemModel
    n_steps : int, default 5

    Raises
    ------
    ConformanceError
        Naming the component and the failed check.

    See Also
    --------
    check_controller : the check of a controller.
    check_noise : the check of a noise model.
    slspy.systems.SystemModel : the contract checked.

    Examples
    --------
    A built-in plant passes (the check returns ``None``):

    >>> import slspy
    >>> from slspy.testing import check_system
    >>> check_system(slspy.systems.chain(3)) is None
    True
    """
    n_steps = as_count(n_steps, "n_steps", minimum=1)
    c = _Checker(obj, "system")
    if not isinstance(obj, SystemModel):
        c.fail("type", f"expected a slspy.SystemModel subclass instance; got {type(obj).__name__}.")
    n_x, n_u, n_w = c.count("n_states"), c.count("n_inputs"), c.count("n_disturbances")
    n_y, n_z = c.count("n_outputs"), c.count("n_regulated")
    if not isinstance(obj.state_feedback, (bool, np.bool_)):
        c.fail("dimensions", f"state_feedback must be a bool; got {obj.state_feedback!r}.")
    if obj.state_feedback and n_y != n_x:
        c.fail("state feedback", f"state_feedback=True needs n_outputs == n_states; got {n_y} and {n_x}.")

    # each step keeps its inputs and three recorded runs of every signal (numpy arrays of ~100 bytes of overhead)
    check_memory(n_steps * (8.0 * 3 * (n_x + n_u + n_w + n_y + n_z) + 1000.0), f"check_system with n_steps={n_steps}",
                 advice="A few steps exercise the contract; use the default n_steps=5.")
    rng = np.random.default_rng(_SEED)
    inputs = [(rng.standard_normal(n_u), rng.standard_normal(n_w)) for _ in range(n_steps)]

    def run(check: str) -> list[tuple[np.ndarray, ...]]:
        c.call(check, "reset()", obj.reset)
        trace = []
        for u, w in inputs:
            u_in, w_in = _frozen(u, w)
            x = c.vector(check, "state", c.call(check, "state", lambda: obj.state), n_x)
            y, z = _outputs(c, check, obj, u_in, w_in, n_y, n_z)
            c.same("outputs does not change the state", x, c.vector(check, "state", obj.state, n_x),
                   "the state changed during outputs(u, w); outputs must be side-effect free.")
            y2, z2 = _outputs(c, check, obj, u_in, w_in, n_y, n_z)
            c.same("outputs is repeatable", np.concatenate([y, z]), np.concatenate([y2, z2]),
                   "two calls of outputs(u, w) with the same state and inputs returned different values.")
            if obj.state_feedback:
                c.same("state feedback", y, x, "state_feedback=True but y differs from the state.")
            c.call(check, "step(u, w)", lambda u_in=u_in, w_in=w_in: obj.step(u_in, w_in))
            c.same("inputs are not mutated", np.concatenate([u_in, w_in]), np.concatenate([u, w]),
                   "outputs(u, w) or step(u, w) modified the arrays u or w passed to it.")
            trace.append((x, y, z))
        return trace

    first = run("run")
    c.call("reset restores the start", "reset()", obj.reset)
    start = c.vector("reset restores the start", "state", obj.state, n_x)
    c.same("reset restores the start", start, first[0][0] if first else start,
           "the state after reset() differs from the state at the start of the previous run.")
    second = run("reset restores the start")
    for t, (a, b) in enumerate(zip(first, second)):
        for name, p, q in zip("xyz", a, b):
            c.same("reset restores the start", p, q,
                   f"after reset(), the same inputs gave a different {name} at step {t}.")

    d22 = c.call("input feedthrough", "input_feedthrough", lambda: obj.input_feedthrough)
    if d22 is not None:
        d22 = d22.toarray() if sp.issparse(d22) else np.asarray(d22, dtype=float)
        if d22.shape != (n_y, n_u):
            c.fail("input feedthrough", f"input_feedthrough has shape {d22.shape}; expected ({n_y}, {n_u}).")
        c.call("input feedthrough", "reset()", obj.reset)
        u, w = inputs[0]
        y_u, _ = _outputs(c, "input feedthrough", obj, u.copy(), w.copy(), n_y, n_z)
        y_0, _ = _outputs(c, "input feedthrough", obj, np.zeros(n_u), w.copy(), n_y, n_z)
        expected = d22 @ u
        if not np.allclose(y_u - y_0, expected, rtol=1e-9, atol=1e-9 * (1 + np.abs(expected).max(initial=0))):
            c.fail("input feedthrough", "the declared input_feedthrough D22 does not match y(u) - y(0) = D22 u.")
    c.call("run", "reset()", obj.reset)


def _outputs(c: _Checker, check: str, obj: SystemModel, u, w, n_y: int, n_z: int):
    out = c.call(check, "outputs(u, w)", lambda: obj.outputs(u, w))
    if not isinstance(out, tuple) or len(out) != 2:
        c.fail(check, f"outputs(u, w) must return a pair (y, z); got {type(out).__name__}.")
    return c.vector(check, "outputs(u, w)[0] (y)", out[0], n_y), c.vector(check, "outputs(u, w)[1] (z)", out[1], n_z)


def check_controller(obj: Any, *, n_steps: int = 5) -> None:
    """Check that ``obj`` honours the :class:`~slspy.ControllerModel` contract.

    Checked: it is a ControllerModel; ``n_measurements`` and ``n_controls``
    are non-negative ints and ``output(y)`` has shape ``(n_controls,)`` with
    finite entries; ``output`` does not change the internal state (extra calls
    of ``output`` with other measurements leave the run unchanged) and does not
    modify ``y``; ``update`` does not modify ``y`` or ``u``; ``reset``
    restores the start (random measurements from a fixed rng, ``reset``, run
    again: identical); a declared ``feedthrough`` has shape
    ``(n_controls, n_measurements)`` and matches ``output(y) - output(0)``.

    Parameters
    ----------
    obj : ControllerModel
    n_steps : int, default 5

    Raises
    ------
    ConformanceError

    See Also
    --------
    check_system : the check of a plant.
    check_noise : the check of a noise model.
    slspy.controllers.ControllerModel : the contract checked.

    Examples
    --------
    A controller whose output changes its own gain fails the reset check:

    >>> import slspy
    >>> from slspy.testing import check_controller
    >>> class Drifting(slspy.StaticController):
    ...     def output(self, y):
    ...         self.K = 2 * self.K
    ...         return super().output(y)
    >>> check_controller(slspy.StaticController([[1.0]])) is None
    True
    >>> try:
    ...     check_controller(Drifting([[1.0]]))
    ... except slspy.ConformanceError as error:
    ...     print(str(error)[:55])
    controller Drifting failed check 'reset restores the st
    """
    n_steps = as_count(n_steps, "n_steps", minimum=1)
    c = _Checker(obj, "controller")
    if not isinstance(obj, ControllerModel):
        c.fail("type", f"expected a slspy.ControllerModel subclass instance; got {type(obj).__name__}.")
    n_y, n_u = c.count("n_measurements"), c.count("n_controls")
    check_memory(n_steps * (8.0 * 4 * (n_y + n_u) + 1000.0), f"check_controller with n_steps={n_steps}",
                 advice="A few steps exercise the contract; use the default n_steps=5.")
    rng = np.random.default_rng(_SEED)
    ys = [rng.standard_normal(n_y) for _ in range(n_steps)]
    probes = [rng.standard_normal(n_y) for _ in range(n_steps)]

    def output(check: str, y: np.ndarray) -> np.ndarray:
        y_in = y.copy()
        u = c.vector(check, "output(y)", c.call(check, "output(y)", lambda: obj.output(y_in)), n_u)
        c.same("inputs are not mutated", y_in, y, "output(y) modified the array y passed to it.")
        return u

    def run(check: str, *, probe: bool) -> list[np.ndarray]:
        c.call(check, "reset()", obj.reset)
        us = []
        for y, p in zip(ys, probes):
            if probe:
                output(check, p)
            u = output(check, y)
            if probe:
                u2 = output(check, y)
                c.same("output does not change the state", u, u2,
                       "two calls of output(y) with the same y returned different controls.")
            y_in, u_in = y.copy(), u.copy()
            c.call(check, "update(y, u)", lambda y_in=y_in, u_in=u_in: obj.update(y_in, u_in))
            c.same("inputs are not mutated", np.concatenate([y_in, u_in]), np.concatenate([y, u]),
                   "update(y, u) modified the arrays y or u passed to it.")
            us.append(u)
        return us

    first = run("run", probe=False)
    second = run("reset restores the start", probe=False)
    for t, (a, b) in enumerate(zip(first, second)):
        c.same("reset restores the start", a, b,
               f"after reset(), the same measurements gave a different u at step {t}.")
    third = run("output does not change the state", probe=True)
    for t, (a, b) in enumerate(zip(first, third)):
        c.same("output does not change the state", a, b,
               f"extra calls of output(...) changed the control at step {t}; output must be side-effect free.")

    k0 = c.call("feedthrough", "feedthrough", lambda: obj.feedthrough)
    if k0 is not None:
        k0 = k0.toarray() if sp.issparse(k0) else np.asarray(k0, dtype=float)
        if k0.shape != (n_u, n_y):
            c.fail("feedthrough", f"feedthrough has shape {k0.shape}; expected ({n_u}, {n_y}).")
        c.call("feedthrough", "reset()", obj.reset)
        diff = output("feedthrough", ys[0]) - output("feedthrough", np.zeros(n_y))
        expected = k0 @ ys[0]
        if not np.allclose(diff, expected, rtol=1e-9, atol=1e-9 * (1 + np.abs(expected).max(initial=0))):
            c.fail("feedthrough", "the declared feedthrough K0 does not match output(y) - output(0) = K0 y.")
    c.call("run", "reset()", obj.reset)


def check_noise(obj: Any, *, horizon: int = 6) -> None:
    """Check that ``obj`` honours the :class:`~slspy.NoiseModel` contract.

    Checked: it is a NoiseModel; ``n_w`` is a non-negative int;
    ``generate(h)`` returns a finite ``(h, n_w)`` block for ``h = 0, 1,
    horizon``; the same horizon gives the same realization every time, also
    after generating other horizons in between (determinism).

    Parameters
    ----------
    obj : NoiseModel
    horizon : int, default 6
        The longest horizon generated (a :class:`~slspy.noise.FixedNoise` must
        hold at least this many samples).

    Raises
    ------
    ConformanceError

    See Also
    --------
    check_system : the check of a plant.
    check_controller : the check of a controller.
    slspy.noise.NoiseModel : the contract checked.

    Examples
    --------
    >>> import slspy
    >>> from slspy.testing import check_noise
    >>> check_noise(slspy.noise.GaussianNoise(2, rng=0)) is None
    True
    """
    horizon = as_count(horizon, "horizon", minimum=1)
    c = _Checker(obj, "noise")
    if not isinstance(obj, NoiseModel):
        c.fail("type", f"expected a slspy.NoiseModel subclass instance; got {type(obj).__name__}.")
    n_w = c.count("n_w")

    def block(h: int) -> np.ndarray:
        out = c.call("generate", f"generate({h})", lambda: obj.generate(h))
        arr = np.asarray(out, dtype=float)
        if arr.shape != (h, n_w):
            c.fail("generate", f"generate({h}) returned shape {arr.shape}; expected ({h}, {n_w}).")
        if not np.all(np.isfinite(arr)):
            c.fail("generate", f"generate({h}) returned NaN or infinite entries.")
        return arr.copy()

    first = block(horizon)
    block(0)
    block(1)
    again = block(horizon)
    c.same("determinism", first, again,
           f"two calls of generate({horizon}) returned different realizations; restore the rng state on every call.")
