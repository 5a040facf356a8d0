"""Objective and constraint modules: the bases every parametrization builds on.

The objective is composed as in the paper, ``g = g3(Phi, g2(Phi, g1(Phi, 0)))``:
the algorithm walks its module list in order and hands each module the maps
``phi`` and the objective accumulated so far. Constraints inherit from
objectives (a constraint may add variables and penalize them) and add to the
list of constraints.

Modules declare what they are, so that solve paths decide without looking at
types:

``parametrization`` (class attribute)
    ``"sls"``, ``"iop"`` or ``None`` (generic: works on any variables, as
    :class:`Weighted`, :class:`Scale` and :class:`Custom` do). An algorithm
    refuses a module of another parametrization.
:attr:`Objective.quadratic`
    ``compose_quadratic`` gives this module's term exactly (the direct KKT
    paths need it).
:attr:`Objective.column_separable`
    ``compose_columns`` says how the term splits over the columns of the maps
    (the column paths need it).
:attr:`Constraint.linear_equality`, :attr:`Constraint.support_only`
    the constraint is linear equalities ``E v = e`` / only a support.

A capability is inherited only together with the ``compose`` it describes: a
subclass that overrides ``compose`` without also overriding
``compose_quadratic`` (or ``compose_columns``) loses that capability, since
the framework cannot know that the new ``compose`` is still quadratic (or
separable). Subclasses that keep ``compose`` keep every fast path.
:func:`slspy.testing.check_objective` and :func:`slspy.testing.check_constraint`
check that the hooks agree.
"""

from __future__ import annotations

import numbers
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_positive_float
from slspy.exceptions import InvalidValueError

__all__ = [
    "Objective", "Constraint", "Weighted", "Scale", "Custom", "ColumnObjective", "dense_support", "sparse_support",
]


def _owner(cls: type, name: str) -> type | None:
    """The class in ``cls``'s MRO that defines ``name``."""
    for klass in cls.__mro__:
        if name in klass.__dict__:
            return klass
    return None


def _follows(obj: Any, hook: str, base: type, *, of: str = "compose") -> bool:
    """Whether ``hook`` is implemented (below ``base``) at or below the class that defines ``of``."""
    hook_owner, compose_owner = _owner(type(obj), hook), _owner(type(obj), of)
    return hook_owner is not None and hook_owner is not base and issubclass(hook_owner, compose_owner or object)


@dataclass(frozen=True)
class ColumnObjective:
    """A column-separable objective: weighted H2 terms and element-wise l1 terms.

    ``h2`` holds ``(alpha, weights)`` with ``weights`` the dict of an
    :class:`~slspy.sls.H2` (``C1, D12, B1, D21, D11``, ``None`` for the
    system's); ``l1`` holds ``(alpha, map name or None, weight)`` of an
    :class:`~slspy.sls.ElementwiseL1`. Both are sums over columns of the maps
    (H2 when ``B1 B1'`` is diagonal), so the column paths solve one small
    problem per column.

    See Also
    --------
    slspy.sls.ColumnsPath : the path that solves it column by column.
    slspy.sls.QuadraticForm : the form of the direct (KKT) paths.

    Examples
    --------
    ``H2`` and ``ElementwiseL1`` compose to one H2 term and one l1 term:

    >>> import slspy
    >>> from slspy.sls import H2, ColumnObjective, ElementwiseL1
    >>> plant = slspy.systems.chain(4)
    >>> objective = H2().compose_columns(plant, 10, ColumnObjective())
    >>> objective = ElementwiseL1(weight=0.1).compose_columns(plant, 10, objective)
    >>> len(objective.h2), len(objective.l1), float(objective.l1[0][2])
    (1, 1, 0.1)
    """

    h2: tuple[tuple[float, dict[str, Any]], ...] = ()
    l1: tuple[tuple[float, str | None, np.ndarray], ...] = ()

    def scaled(self, alpha: float) -> ColumnObjective:
        return ColumnObjective(
            tuple((alpha * a, w) for a, w in self.h2), tuple((alpha * a, n, w) for a, n, w in self.l1)
        )

    def plus(self, other: ColumnObjective) -> ColumnObjective:
        return ColumnObjective(self.h2 + other.h2, self.l1 + other.l1)

    @property
    def empty(self) -> bool:
        return not self.h2 and not self.l1


class Objective(ABC):
    """An objective module: ``compose(phi, h)`` returns ``g_i(Phi, h)``.

    What a subclass overrides:

    ``compose(phi, h) -> cvxpy expression`` (required)
        Called once per solve, in module order, with the problem's variables
        (:class:`~slspy.synthesis.core.variables.FIRVariables`) and the
        objective so far (the constant ``0`` for the first module). Return the
        new accumulated objective; most modules return ``term + h``.
    ``compose_quadratic(phi, h) -> quadratic objective | None`` (optional)
        The same composition for the direct KKT paths, where ``h`` is a
        :class:`~slspy.synthesis.core.quadratic.QuadraticObjective`
        (``phi.zero_quadratic()`` for the first module): return
        ``h.plus(term)``. Declaring it makes :attr:`quadratic` true.
    ``compose_columns(system, horizon, h) -> ColumnObjective | None`` (optional)
        The same composition as a :class:`ColumnObjective`, for the column
        paths. Declaring it makes :attr:`column_separable` true.
    ``report(phi) -> dict`` (optional)
        Called after the solve; the returned values are merged into
        ``SynthesisResult.info`` (for example an achieved norm or residual).
    ``supports_output_feedback`` / ``supports_state_feedback`` (class flags)
        The algorithm raises :class:`~slspy.NotSupportedError` before building
        anything when a module is used where it does not apply.
    ``parametrization`` (class attribute)
        ``"sls"``, ``"iop"`` or ``None`` for a generic module.
    ``column_coupling`` (class attribute, optional)
        Why the module couples the columns (shown when a column path is refused).

    ``alpha * module`` weights a module: ``alpha * g(Phi, 0) + h``.
    """

    parametrization: str | None = None
    supports_state_feedback: bool = True
    supports_output_feedback: bool = True
    column_coupling: str | None = None

    @abstractmethod
    def compose(self, phi: Any, h: Any) -> Any:
        """Return the accumulated objective after this module."""

    def compose_quadratic(self, phi: Any, h: Any) -> Any:
        return None

    def compose_columns(self, system: Any, horizon: int, h: ColumnObjective) -> ColumnObjective | None:
        return None

    @property
    def quadratic(self) -> bool:
        """Whether :meth:`compose_quadratic` describes this module's :meth:`compose`."""
        return _follows(self, "compose_quadratic", Objective)

    @property
    def column_separable(self) -> bool:
        """Whether :meth:`compose_columns` describes this module's :meth:`compose`."""
        return _follows(self, "compose_columns", Objective)

    def preferred_solver(self, phi: Any) -> tuple[str, dict[str, Any]] | None:
        """``(solver, options)`` this module works best with, or ``None`` (the default).

        Consulted only when the user did not choose a solver: the first module
        with a preference decides (for example a large LMI goes to SCS).
        """
        return None

    def report(self, phi: Any) -> dict[str, Any]:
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


class Weighted(Objective):
    """``alpha * g(Phi, 0) + h`` for a wrapped objective ``g`` (from ``alpha * module``).

    See Also
    --------
    Scale : scales everything accumulated so far.
    slspy.sls.SLSObjective : the modules it wraps.

    Examples
    --------
    ``alpha * module`` builds one:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4)
    >>> h2 = (SLS(horizon=10) + H2()).solve(plant).objective_value
    >>> weighted = SLS(horizon=10) + 3 * H2()
    >>> type(weighted.modules[-1]).__name__, bool(np.isclose(weighted.solve(plant).objective_value, 3 * h2))
    ('Weighted', True)
    """

    def __init__(self, module: Objective, alpha: float) -> None:
        if not isinstance(module, Objective):
            raise InvalidValueError(f"Weighted needs an objective module; got {type(module).__name__}.")
        self.module = module
        self.alpha = as_positive_float(alpha, "alpha", allow_zero=True)
        self.supports_state_feedback = module.supports_state_feedback
        self.supports_output_feedback = module.supports_output_feedback
        self.parametrization = module.parametrization
        self.column_coupling = module.column_coupling

    def compose(self, phi: Any, h: Any) -> Any:
        return self.alpha * self.module.compose(phi, 0) + h

    def compose_quadratic(self, phi: Any, h: Any) -> Any:
        q = self.module.compose_quadratic(phi, h.zero_like())
        return None if q is None else h.plus(q.scaled(self.alpha))

    def compose_columns(self, system: Any, horizon: int, h: ColumnObjective) -> ColumnObjective | None:
        q = self.module.compose_columns(system, horizon, ColumnObjective())
        return None if q is None else h.plus(q.scaled(self.alpha))

    @property
    def quadratic(self) -> bool:
        return self.module.quadratic

    @property
    def column_separable(self) -> bool:
        return self.module.column_separable

    def preferred_solver(self, phi: Any) -> tuple[str, dict[str, Any]] | None:
        return self.module.preferred_solver(phi)

    def report(self, phi: Any) -> dict[str, Any]:
        return self.module.report(phi)

    def __repr__(self) -> str:
        return f"{self.alpha!r} * {self.module!r}"


class Scale(Objective):
    """``g(Phi, h) = alpha * h``: scales everything accumulated so far (the paper's g_mul).

    See Also
    --------
    Weighted : scales one module instead of everything before it.

    Examples
    --------
    Scaling the accumulated objective keeps the minimizer and scales the optimum:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4)
    >>> h2 = (SLS(horizon=10) + H2()).solve(plant).objective_value
    >>> from slspy.sls import Scale
    >>> scaled = (SLS(horizon=10) + H2() + Scale(2.0)).solve(plant)
    >>> bool(np.isclose(scaled.objective_value, 2 * h2))
    True
    """

    def __init__(self, alpha: float) -> None:
        self.alpha = as_positive_float(alpha, "alpha", allow_zero=True)

    def compose(self, phi: Any, h: Any) -> Any:
        return self.alpha * h

    def compose_quadratic(self, phi: Any, h: Any) -> Any:
        return h.scaled(self.alpha)

    def compose_columns(self, system: Any, horizon: int, h: ColumnObjective) -> ColumnObjective:
        return h.scaled(self.alpha)

    def __repr__(self) -> str:
        return f"Scale({self.alpha!r})"


def _constant_value(constant: Any) -> np.ndarray:
    """The numbers of a cvxpy constant (dense or sparse)."""
    value = constant.value
    return np.asarray(value.data if hasattr(value, "tocoo") else value, dtype=complex)


def _is_expression(value: Any) -> bool:
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return bool(np.isfinite(float(value)))
    import cvxpy as cp

    return isinstance(value, cp.Expression) and value.is_scalar()


class Custom(Objective):
    """A user's function as a module: ``g(Phi, h) = function(phi, h)``.

    ``function`` receives the problem's variables (for SLS an
    :class:`~slspy.synthesis.sls.maps.SLSVariables`: use
    ``phi.coefficient("x", tau)`` for a cvxpy matrix, or ``phi.linear(...)``
    for a vectorized term) and the accumulated objective, and returns a convex
    scalar cvxpy expression (usually ``term + h``). Anything else (``None``, an
    array, a non-scalar) raises :class:`~slspy.InvalidValueError`. A Custom
    module is solved through cvxpy.

    See Also
    --------
    slspy.sls.SLSObjective : subclass it for an objective with its own fast paths.
    slspy.sls.H2 : the built-in objective the example rewrites.

    Examples
    --------
    The chain's H2 objective written by hand (``C1 = [I; 0]``, ``D12 = [0; I]``, ``B1 = I``) has the
    built-in optimum:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4)
    >>> h2 = (SLS(horizon=10) + H2()).solve(plant).objective_value
    >>> import cvxpy as cp
    >>> from slspy.sls import Custom
    >>> def energy(phi, h):
    ...     return sum(cp.sum_squares(phi.coefficient(k, t)) for k in ("x", "u") for t in range(11)) + h
    >>> result = (SLS(horizon=10) + Custom(energy)).solve(plant)
    >>> bool(np.isclose(result.objective_value, h2, rtol=1e-6)), result.info["path"]
    (True, 'cvxpy')
    """

    def __init__(self, function: Callable[[Any, Any], Any], *, output_feedback: bool = True) -> None:
        if not callable(function):
            raise InvalidValueError(f"Custom needs a callable (phi, h) -> expression; got {type(function).__name__}.")
        self.function = function
        self.supports_output_feedback = output_feedback

    def compose(self, phi: Any, h: Any) -> Any:
        out = self.function(phi, h)
        name = getattr(self.function, "__name__", self.function)
        if isinstance(out, numbers.Real) and not isinstance(out, bool) and not np.isfinite(float(out)):
            raise InvalidValueError(
                f"the Custom function {name!r} returned {float(out)}; it must return a finite scalar cvxpy "
                "expression (usually `term + h`)."
            )
        if getattr(out, "is_complex", lambda: False)() is True:
            raise InvalidValueError(
                f"the Custom function {name!r} returned a complex expression; an objective must be real "
                "(take cp.abs(...) or cp.real(...) of a complex term)."
            )
        if any(not np.all(np.isfinite(_constant_value(c))) for c in getattr(out, "constants", list)()):
            raise InvalidValueError(
                f"the Custom function {name!r} returned an expression with a NaN or infinite constant; every "
                "number in it must be finite."
            )
        if not _is_expression(out):
            raise InvalidValueError(
                f"the Custom function {getattr(self.function, '__name__', self.function)!r} returned "
                f"{type(out).__name__}; it must return a scalar cvxpy expression (usually `term + h`)."
            )
        return out

    def __repr__(self) -> str:
        return f"Custom({getattr(self.function, '__name__', 'function')})"


class Constraint(Objective):
    """A constraint module (an objective too, so it may penalize what it adds).

    What a subclass overrides (all optional; a constraint overrides at least one):

    ``support(system, horizon) -> dict[name, mask] | None``
        Called first, before any variable exists: boolean masks of shape
        ``(T+1, rows, cols)`` per map name. The algorithm intersects all masks
        and creates variables only for allowed entries. A constraint that
        declares only this is :attr:`support_only` and keeps every path,
        including the column decomposition.
    ``sparse_support(system, horizon) -> dict[name, list of sparse] | None``
        The same supports as one sparse boolean matrix per ``tau = 0..T``
        (the column paths use it; the default converts :meth:`support`).
        Override it for large networks.
    ``constraints(phi) -> list[cvxpy.Constraint]``
        Called after the variables exist.
    ``equalities(phi) -> list[(E, e)] | None``
        Linear equalities ``E v = e`` for the direct KKT path (``E`` sparse on
        the decision vector). ``None`` (the default) means "not expressible as
        equalities" when :meth:`constraints` is overridden.
    ``compose(phi, h)``
        Defaults to ``h`` (no change to the objective).
    """

    def compose(self, phi: Any, h: Any) -> Any:
        return h

    def compose_quadratic(self, phi: Any, h: Any) -> Any:
        return h

    def compose_columns(self, system: Any, horizon: int, h: ColumnObjective) -> ColumnObjective | None:
        return h

    def __mul__(self, alpha: object):
        return NotImplemented  # a constraint has no weight

    __rmul__ = __mul__

    def support(self, system: Any, horizon: int) -> dict[str, np.ndarray] | None:
        return None

    def sparse_support(self, system: Any, horizon: int) -> dict[str, list[sp.csr_array]] | None:
        """Per-``tau`` sparse supports, ``tau = 0..T`` (default: from :meth:`support`; equal taps share an object)."""
        dense = self.support(system, horizon)
        if dense is None:
            return None
        if not isinstance(dense, dict):
            raise InvalidValueError(f"{self!r}.support must return a dict {{map name: mask}} or None; "
                                    f"got {type(dense).__name__}.")
        out = {}
        for name, mask in dense.items():
            seen: dict[bytes, sp.csr_array] = {}
            taps = []
            for t in range(np.shape(mask)[0]):
                tap = np.asarray(mask[t]) != 0
                key = np.packbits(tap).tobytes() + bytes(str(tap.shape), "ascii")
                if key not in seen:
                    m = sp.csr_array(tap)
                    m.eliminate_zeros()
                    m.sort_indices()
                    seen[key] = m
                taps.append(seen[key])
            out[name] = taps
        return out

    def constraints(self, phi: Any) -> list[Any]:
        eqs = self.equalities(phi)
        return [] if not eqs else [phi.expression(E) == e for E, e in eqs]

    def equalities(self, phi: Any) -> list[tuple[sp.csr_array, np.ndarray]] | None:
        if type(self).constraints is not Constraint.constraints:
            return None
        return []

    @property
    def linear_equality(self) -> bool:
        """Whether the constraint is exactly its :meth:`equalities` (the direct paths need it)."""
        return _owner(type(self), "constraints") is Constraint or _follows(self, "equalities", Constraint,
                                                                            of="constraints")

    @property
    def support_only(self) -> bool:
        """Whether the constraint is only a support (no equalities, constraints or objective term)."""
        cls = type(self)
        return all(_owner(cls, hook) is Constraint for hook in ("constraints", "equalities", "compose"))

    @property
    def column_separable(self) -> bool:
        """Support-only constraints split by columns; others must say so themselves."""
        return self.support_only


def _below(a: type | None, b: type | None) -> bool:
    """Whether class ``a`` is strictly more derived than ``b``."""
    return a is not None and b is not None and a is not b and issubclass(a, b)


def dense_support(module: Constraint, system: Any, horizon: int) -> dict[str, np.ndarray] | None:
    """``module``'s masks ``(T+1, rows, cols)``, from whichever support hook it declares last.

    A subclass that overrides only ``sparse_support`` has its dense masks
    made from the sparse taps, so that every solve path sees one support.
    """
    cls = type(module)
    if _below(_owner(cls, "sparse_support"), _owner(cls, "support")):
        sparse = module.sparse_support(system, horizon)
        if sparse is None:
            return None
        return {name: np.stack([sp.csr_array(t).toarray() != 0 for t in taps]) for name, taps in sparse.items()}
    return module.support(system, horizon)


def sparse_support(module: Constraint, system: Any, horizon: int) -> dict[str, list[sp.csr_array]] | None:
    """``module``'s per-``tau`` sparse supports, from whichever support hook it declares last.

    A subclass that overrides only ``support`` (say of :class:`~slspy.sls.Locality`)
    has its sparse taps converted from its masks, not inherited unchanged.
    """
    cls = type(module)
    if _below(_owner(cls, "support"), _owner(cls, "sparse_support")):
        return Constraint.sparse_support(module, system, horizon)
    return module.sparse_support(system, horizon)
