"""MPCController: SLS-MPC as a :class:`~slspy.ControllerModel` for :class:`slspy.Simulator`, and how it is saved.

An MPC controller is saved as its :class:`~slspy.mpc.SLSMPC` configuration
(the plant, horizon, locality, weights, constraints, disturbance set, method,
options and terminal set: every constructor argument of ``SLSMPC``); loading
rebuilds the ``SLSMPC`` from it and compiles a new engine. Each piece is a
registered object of :mod:`slspy.persistence` (:func:`~slspy.persistence.register_object`,
keyed by class), so a new disturbance set is one entry of :data:`_CODECS`
below; an instance of a class without an entry is refused by ``save()``
(:class:`~slspy.InvalidValueError`) before anything is written.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._io.registry import register_object
from slspy._validation import as_vector
from slspy.controllers.base import ControllerModel
from slspy.exceptions import InvalidTypeError
from slspy.mpc.constraints import LinearConstraint
from slspy.mpc.disturbances import EllipsoidalDisturbance, LocallyBoundedDisturbance, PolytopicDisturbance
from slspy.mpc.terminal import TerminalSet
from slspy.systems.lti import LTISystem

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

    See Also
    --------
    SLSMPC.controller : builds one.
    MPCResult : one entry of ``results``.
    slspy.Simulator : runs it in closed loop.

    Examples
    --------
    In closed loop, the input applied at each step is the first input of the problem solved from the state
    reached:

    >>> import numpy as np, slspy
    >>> from slspy.mpc import SLSMPC, LinearConstraint
    >>> plant = slspy.LTISystem(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]], B1=np.eye(2))
    >>> mpc = SLSMPC(plant, horizon=10, input_constraints=[LinearConstraint([[1.0]], lower=-2, upper=2)])
    >>> w = np.zeros((5, 2))
    >>> w[0] = [0.5, 0.0]
    >>> noise = slspy.noise.FixedNoise(w)
    >>> run = slspy.Simulator(system=plant, controller=mpc.controller(), noise=noise, horizon=5).run()
    >>> bool(np.allclose(run.u[2], mpc.solve(run.x[2]).u, atol=1e-6))
    True
    """

    def __init__(self, mpc: Any) -> None:
        # what the controller needs of its SLSMPC (this module does not import slsmpc, which builds controllers)
        if not all(callable(getattr(mpc, name, None)) for name in ("_new_engine", "_run_from")):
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

    def _init_arguments(self) -> dict[str, Any]:
        # the configuration only: a loaded controller starts reset, with a newly compiled engine
        return {"mpc": self.mpc}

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


# -- saving: the SLSMPC configuration, piece by piece -------------------------------------------------------------


def _system_fields(system: LTISystem) -> dict[str, Any]:
    fields: dict[str, Any] = dict(system.matrices())
    if system.state_feedback:  # y = x: C2, D21 and D22 are implied (and must not be passed)
        for name in ("C2", "D21", "D22"):
            del fields[name]
    return {**fields, "state_feedback": system.state_feedback, "x0": system.x0, "dt": system.dt}


def _bounded_fields(matrix: str) -> Any:
    return lambda value: {matrix: getattr(value, matrix), "lower": value.lower, "upper": value.upper}


def _bounded_build(cls: type, matrix: str) -> Any:
    return lambda fields: cls(fields[matrix], lower=fields["lower"], upper=fields["upper"])


def _dataclass_fields(value: Any) -> dict[str, Any]:
    return {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}


#: class -> (fields(obj) -> dict, build(dict) -> obj): what an MPC controller file may hold besides plain values.
#: A new disturbance set (or terminal ingredient) is one more entry here. SLSMPC registers itself (slsmpc.py).
_CODECS: Mapping[type, tuple[Any, Any]] = MappingProxyType({
    LTISystem: (_system_fields, lambda fields: LTISystem(**fields)),
    LinearConstraint: (_bounded_fields("K"), _bounded_build(LinearConstraint, "K")),
    # the disturbance sets save and rebuild themselves (DisturbanceSet.fields / from_fields)
    **{cls: (cls.fields, cls.from_fields)
       for cls in (PolytopicDisturbance, LocallyBoundedDisturbance, EllipsoidalDisturbance)},
    TerminalSet: (_dataclass_fields, lambda fields: TerminalSet(**fields)),
})  # read-only: a constant table


def _writable(build: Any) -> Any:
    """``build`` given writable copies of the sparse fields (a loaded file's arrays are read-only, and the ADMM
    engine tidies sparse weights in place)."""
    def run(fields: dict[str, Any]) -> Any:
        return build({k: v.copy() if sp.issparse(v) else v for k, v in fields.items()})

    return run


def _register() -> None:
    for cls, (fields, build) in _CODECS.items():
        register_object(cls, fields=fields, build=_writable(build))


_register()
