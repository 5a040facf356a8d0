"""MPCController: SLS-MPC as a :class:`~slspy.ControllerModel` for :class:`slspy.Simulator`."""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy._validation import as_vector
from slspy.controllers.base import ControllerModel
from slspy.exceptions import InvalidTypeError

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
        from slspy.mpc.slsmpc import SLSMPC  # (slsmpc imports this module for SLSMPC.controller)

        if not isinstance(mpc, SLSMPC):
            raise InvalidTypeError(f"mpc must be a slspy.mpc.SLSMPC; got {type(mpc).__name__}. Build the controller "
                                   "with SLSMPC(system, horizon=...).controller().")
        self.mpc = mpc
        self.n_measurements = mpc.n_states
        self.n_controls = mpc.n_inputs
        self._engine = mpc._new_engine()
        self._results: list[Any] = []
        # (y, result, engine state after that solve) of the last output(y); the state an output starts from is
        # the one of the last *recorded* step (None: a cold start), so output(y) has no side effect on later steps
        self._pending: tuple[np.ndarray, Any, Any] | None = None
        self._committed: Any = None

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
        self._committed = None
        self._engine.warm = False

    def _solve(self, y: np.ndarray) -> tuple[Any, Any]:
        y = as_vector(y, "y", size=self.n_measurements)
        if self._pending is not None and np.array_equal(self._pending[0], y):
            return self._pending[1], self._pending[2]
        result, state = self.mpc._run_from(self._engine, y, where=f" at closed-loop step {self.step_count}",
                                           start=self._committed)
        self._pending = (y.copy(), result, state)
        return result, state

    def output(self, y: np.ndarray) -> np.ndarray:
        """``u(0)`` of the MPC problem solved from ``y = x`` (typed errors from :meth:`SLSMPC.solve`).

        It depends only on ``y`` and the recorded steps: an ``output`` call for another ``y`` does not change
        what the next steps start from (ADMM's warm start is that of the last :meth:`update`).
        """
        return np.array(self._solve(y)[0].u)

    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        result, state = self._solve(y)
        self._results.append(result)
        self._committed = state
        self._pending = None

    def __getstate__(self) -> dict[str, Any]:
        # the compiled engine is rebuilt on unpickling (the recorded steps and the warm start are kept)
        state = self.__dict__.copy()
        state["_engine"] = None
        state["_pending"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._engine = self.mpc._new_engine()

    def __repr__(self) -> str:
        return f"MPCController({self.mpc!r})"
