"""The Simulator conceptual component."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, as_positive_float, to_dense
from slspy.controllers.base import ControllerModel
from slspy.exceptions import ConvergenceError, DimensionError, InvalidValueError
from slspy.noise.base import NoiseModel
from slspy.noise.models import ZeroNoise
from slspy.simulation.result import SimulationResult
from slspy.systems.base import SystemModel, _check_step_output, check_dimensions

__all__ = ["Simulator"]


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
    A subclass may override :meth:`settle_loop` to change step 2.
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
    ) -> None:
        if not isinstance(system, SystemModel):
            raise InvalidValueError(f"system must be a SystemModel; got {type(system).__name__}.")
        check_dimensions(system)  # a typed error naming a missing n_* attribute
        if controller is not None and not isinstance(controller, ControllerModel):
            raise InvalidValueError(f"controller must be a ControllerModel or None; got {type(controller).__name__}.")
        if noise is None:
            noise = ZeroNoise(system.n_disturbances)
        if not isinstance(noise, NoiseModel):
            raise InvalidValueError(f"noise must be a NoiseModel or None; got {type(noise).__name__}.")
        if noise.n_w != system.n_disturbances:
            raise DimensionError(
                f"the noise produces w of length {noise.n_w} but the system takes "
                f"{system.n_disturbances} disturbances (n_disturbances)."
            )
        if controller is not None:
            if controller.n_measurements != system.n_outputs:
                raise DimensionError(
                    f"the controller reads {controller.n_measurements} measurements but the system "
                    f"produces {system.n_outputs} (n_outputs)."
                )
            if controller.n_controls != system.n_inputs:
                raise DimensionError(
                    f"the controller produces {controller.n_controls} controls but the system "
                    f"takes {system.n_inputs} (n_inputs)."
                )
        self.system = system
        self.controller = controller
        self.noise = noise
        self.horizon = as_count(horizon, "horizon")
        self.loop_tolerance = as_positive_float(loop_tolerance, "loop_tolerance")
        self.max_loop_iterations = as_count(max_loop_iterations, "max_loop_iterations", minimum=1)

    def run(self) -> SimulationResult:
        """Simulate ``horizon`` steps and return the history."""
        sys_, ctrl, T = self.system, self.controller, self.horizon
        w_all = self.noise.generate(T)
        sys_.reset()
        if ctrl is not None:
            ctrl.reset()
        x = np.zeros((T, sys_.n_states))
        y = np.zeros((T, sys_.n_outputs))
        z = np.zeros((T, sys_.n_regulated))
        u = np.zeros((T, sys_.n_inputs))
        loop = self._loop_solver()
        for t in range(T):
            w = w_all[t]
            x[t] = _check_step_output(sys_, "state", sys_.state, sys_.n_states, step=t)
            ut, yt = loop(w, t)
            _, zt = sys_.outputs(ut, w)
            y[t], u[t], z[t] = yt, ut, _check_step_output(sys_, "z", zt, sys_.n_regulated, step=t)
            if ctrl is not None:
                ctrl.update(yt, ut)
            sys_.step(ut, w)
        return SimulationResult(x=x, y=y, z=z, u=u, w=np.array(w_all))

    # -- the algebraic loop ---------------------------------------------------------
    def _loop_solver(self):
        sys_, ctrl = self.system, self.controller
        n_u = sys_.n_inputs
        zero_u = np.zeros(n_u)
        if ctrl is None:
            return lambda w, t: (zero_u, self._measure(zero_u, w))
        d22 = sys_.input_feedthrough
        if d22 is not None and (sp.issparse(d22) and d22.nnz == 0 or not sp.issparse(d22) and not np.any(d22)):
            return lambda w, t: self._one_pass(w)
        k0 = ctrl.feedthrough
        if d22 is not None and k0 is not None:
            k0 = to_dense(k0)
            m = np.eye(n_u) - k0 @ to_dense(d22)
            try:
                lu = np.linalg.inv(m) if n_u else m
            except np.linalg.LinAlgError:
                raise ConvergenceError(
                    "the algebraic loop is ill-posed: I - K0 D22 is singular (controller "
                    "feed-through times plant feed-through has an eigenvalue 1)."
                ) from None

            def exact(w, t):
                y0 = self._measure(zero_u, w)
                c = self._control(np.zeros_like(y0))
                ut = lu @ (k0 @ y0 + c)
                return ut, self._measure(ut, w)

            return exact
        return self.settle_loop

    def _one_pass(self, w):
        yt = self._measure(np.zeros(self.system.n_inputs), w)
        return self._control(yt), yt

    def settle_loop(self, w: np.ndarray, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Fixed-point iteration for a nonlinear or undeclared loop; returns ``(u, y)``."""
        ut = np.zeros(self.system.n_inputs)
        with np.errstate(over="ignore", invalid="ignore"):  # divergence is reported below, not warned
            for _ in range(self.max_loop_iterations):
                yt = self._measure(ut, w)
                new = self._control(yt)
                step = np.linalg.norm(new - ut)
                if not (np.all(np.isfinite(new)) and np.isfinite(step)):
                    break  # a diverging iteration is never reported as converged
                if step <= self.loop_tolerance * (1.0 + np.linalg.norm(new)):
                    return new, self._measure(new, w)
                ut = new
        raise ConvergenceError(
            f"the algebraic loop y[t] <-> u[t] did not converge at t={t} within "
            f"{self.max_loop_iterations} iterations (tolerance {self.loop_tolerance:g}); declare "
            "input_feedthrough/feedthrough for an exact linear solve, or raise max_loop_iterations."
        )

    def _measure(self, u, w):
        y = np.asarray(self.system.measure(u, w), dtype=float)
        if y.shape != (self.system.n_outputs,):
            raise DimensionError(
                f"{type(self.system).__name__} returned y of shape {y.shape}; expected ({self.system.n_outputs},)."
            )
        return y

    def _control(self, y):
        u = np.asarray(self.controller.output(y), dtype=float)
        if u.shape != (self.system.n_inputs,):
            raise DimensionError(
                f"{type(self.controller).__name__}.output returned u of shape {u.shape}; "
                f"expected ({self.system.n_inputs},)."
            )
        if not np.all(np.isfinite(u)) and np.all(np.isfinite(y)):
            # A diverged loop may carry inf onwards; a controller that makes NaN/inf out of a
            # finite measurement is broken.
            raise InvalidValueError(
                f"{type(self.controller).__name__}.output returned non-finite values for a finite measurement."
            )
        return u
