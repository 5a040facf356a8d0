"""Base classes of SLS objective and constraint modules.

The objective is composed as in the paper, ``g = g3(Phi, g2(Phi, g1(Phi, 0)))``:
the algorithm walks its module list in order and hands each module the maps
``phi`` and the objective accumulated so far. Constraints inherit from
objectives (a constraint may add variables and penalize them) and add to the
list of constraints.
"""

from __future__ import annotations

import numbers
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from slspy.synthesis.sls.maps import SLSVariables

__all__ = ["SLSObjective", "SLSConstraint", "QuadraticForm", "Weighted"]


@dataclass
class QuadraticForm:
    """``sum_i weight_i * ||M_i v - c_i||^2`` — an objective the direct (KKT) path can solve.

    ``terms`` is a list of ``(weight, M, c)`` with ``M`` sparse and ``c`` a vector.
    """

    terms: list[tuple[float, sp.csr_array, np.ndarray]] = field(default_factory=list)

    def scaled(self, alpha: float) -> QuadraticForm:
        return QuadraticForm([(alpha * w, m, c) for w, m, c in self.terms])

    def plus(self, other: QuadraticForm) -> QuadraticForm:
        return QuadraticForm(self.terms + other.terms)

    def value(self, v: np.ndarray) -> float:
        return float(sum(w * np.sum((m @ v - c) ** 2) for w, m, c in self.terms))


class SLSObjective(ABC):
    """An objective module: ``compose(phi, h)`` returns ``g_i(Phi, h)``.

    What a subclass overrides:

    ``compose(phi, h) -> cvxpy expression`` (required)
        Called once per solve, in module order, with the problem's
        :class:`~slspy.synthesis.sls.maps.SLSVariables` and the objective so
        far (the constant ``0`` for the first module). Return the new
        accumulated objective; most modules return ``term + h``.
    ``compose_quadratic(phi, h) -> QuadraticForm | None`` (optional)
        The same composition for the direct KKT path, where ``h`` is a
        :class:`QuadraticForm`. Return ``None`` (the default) if the module
        is not a sum of squares of affine terms; the cvxpy path is then used.
    ``report(phi) -> dict`` (optional)
        Called after the solve; the returned values are merged into
        ``SynthesisResult.info`` (for example an achieved norm or residual).
    ``supports_output_feedback`` / ``supports_state_feedback`` (class flags)
        The algorithm raises :class:`~slspy.NotSupportedError` before building
        anything when a module is used where it does not apply.

    ``alpha * module`` weights a module: ``alpha * g(Phi, 0) + h``.
    """

    supports_state_feedback: bool = True
    supports_output_feedback: bool = True

    @abstractmethod
    def compose(self, phi: SLSVariables, h: Any) -> Any:
        """Return the accumulated objective after this module."""

    def compose_quadratic(self, phi: SLSVariables, h: QuadraticForm) -> QuadraticForm | None:
        return None

    def preferred_solver(self, phi: SLSVariables) -> tuple[str, dict[str, Any]] | None:
        """``(solver, options)`` this module works best with, or ``None`` (the default).

        Consulted only when the user did not choose a solver: the first module
        with a preference decides (for example a large LMI goes to SCS).
        """
        return None

    def report(self, phi: SLSVariables) -> dict[str, Any]:
        """Values to merge into ``SynthesisResult.info`` after the solve (default none).

        Called once after the solve, when ``phi.value(name)`` returns the
        solved maps. Return a dict of plain values (floats, arrays, flags).
        """
        return {}

    def __mul__(self, alpha: object):
        if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real):
            return NotImplemented
        return Weighted(self, float(alpha))

    __rmul__ = __mul__

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class Weighted(SLSObjective):
    """``alpha * g(Phi, 0) + h`` for a wrapped objective ``g`` (from ``alpha * module``)."""

    def __init__(self, module: SLSObjective, alpha: float) -> None:
        from slspy._validation import as_positive_float

        self.module = module
        self.alpha = as_positive_float(alpha, "alpha", allow_zero=True)
        self.supports_state_feedback = module.supports_state_feedback
        self.supports_output_feedback = module.supports_output_feedback

    def compose(self, phi: SLSVariables, h: Any) -> Any:
        return self.alpha * self.module.compose(phi, 0) + h

    def compose_quadratic(self, phi: SLSVariables, h: QuadraticForm) -> QuadraticForm | None:
        q = self.module.compose_quadratic(phi, QuadraticForm())
        return None if q is None else h.plus(q.scaled(self.alpha))

    def report(self, phi: SLSVariables) -> dict[str, Any]:
        return self.module.report(phi)

    def __repr__(self) -> str:
        return f"{self.alpha!r} * {self.module!r}"


class SLSConstraint(SLSObjective):
    """A constraint module (an objective too, so it may penalize what it adds).

    What a subclass overrides (all optional; a constraint overrides at least one):

    ``support(system, horizon) -> dict[name, mask] | None``
        Called first, before any variable exists: boolean masks of shape
        ``(T+1, rows, cols)`` per map name. The algorithm intersects all masks
        and creates variables only for allowed entries.
    ``constraints(phi) -> list[cvxpy.Constraint]``
        Called after the variables exist.
    ``equalities(phi) -> list[(E, e)] | None``
        Linear equalities ``E v = e`` for the direct KKT path (``E`` sparse on
        the decision vector). ``None`` (the default) means "not expressible as
        equalities" when :meth:`constraints` is overridden.
    ``compose(phi, h)``
        Defaults to ``h`` (no change to the objective).
    """

    def compose(self, phi: SLSVariables, h: Any) -> Any:
        return h

    def compose_quadratic(self, phi: SLSVariables, h: QuadraticForm) -> QuadraticForm | None:
        return h

    def __mul__(self, alpha: object):
        return NotImplemented  # a constraint has no weight

    __rmul__ = __mul__

    def support(self, system: Any, horizon: int) -> dict[str, np.ndarray] | None:
        return None

    def constraints(self, phi: SLSVariables) -> list[cp.Constraint]:
        eqs = self.equalities(phi)
        return [] if not eqs else [phi.expression(E) == e for E, e in eqs]

    def equalities(self, phi: SLSVariables) -> list[tuple[sp.csr_array, np.ndarray]] | None:
        if type(self).constraints is not SLSConstraint.constraints:
            return None
        return []
