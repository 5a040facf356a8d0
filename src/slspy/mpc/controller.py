"""MPCController: SLS-MPC as a :class:`~slspy.ControllerModel` for :class:`slspy.Simulator`."""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy.controllers.base import ControllerModel

__all__ = ["MPCController"]


class MPCController(ControllerModel):
    """Receding-horizon control: at every step, solve the SLS-MPC problem from the measured state and apply ``u(0)``.

    Built by :meth:`SLSMPC.controller`. ``output(y)`` solves once per distinct
    measurement (the result is cached, so the simulator may call it again
    without a second solve); ``update`` records the step; ``reset`` clears the
    history and the ADMM warm start.

    Attributes
    ----------
    mpc : SLSMPC
    results : tuple of MPCResult
        The solved steps since the last reset, in order.
    """

    def __init__(self, mpc: Any) -> None:
        self.mpc = mpc
        self.n_measurements = mpc.n_states
        self.n_controls = mpc.n_inputs
        self._engine = mpc._new_engine()
        self._results: list[Any] = []
        self._pending: tuple[np.ndarray, Any] | None = None

    @property
    def results(self) -> tuple:
        return tuple(self._results)

    @property
    def step_count(self) -> int:
        """Steps completed since the last reset."""
        return len(self._results)

    def reset(self) -> None:
        self._results = []
        self._pending = None
        self._engine.warm = False

    def _solve(self, y: np.ndarray) -> Any:
        y = np.asarray(y, dtype=float)
        if self._pending is not None and np.array_equal(self._pending[0], y):
            return self._pending[1]
        result = self.mpc._run(self._engine, y, where=f" at closed-loop step {self.step_count}")
        self._pending = (y.copy(), result)
        return result

    def output(self, y: np.ndarray) -> np.ndarray:
        """``u(0)`` of the MPC problem solved from ``y = x`` (typed errors from :meth:`SLSMPC.solve`)."""
        return np.array(self._solve(y).u)

    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        self._results.append(self._solve(y))
        self._pending = None

    def __repr__(self) -> str:
        return f"MPCController({self.mpc!r})"
