"""One solve's context: the problem a solve path looks at, built on demand.

A :class:`SynthesisProblem` is created by
:meth:`~slspy.synthesis.core.algorithm.ModularAlgorithm.solve` for one call
and handed to every solve path's ``accepts``, ``estimate`` and ``solve``. It
holds the system, the horizon, the modules (defaults included) and the
algorithm's options, and builds the expensive parts (masks, variables,
equations, quadratic forms) only when a path asks for them, once. Nothing in
it is shared with another solve, which is what makes concurrent solves in
threads safe.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.synthesis.core.equations import collect_equalities, stack_equalities
from slspy.synthesis.core.modules import Constraint, Objective

__all__ = ["SynthesisProblem"]


class SynthesisProblem:
    """The problem of one solve (see the module docstring).

    Attributes
    ----------
    algorithm : ModularAlgorithm
        The algorithm being solved (its hooks build the parametrization's parts).
    system : SystemModel
    horizon : int
    modules : tuple of Objective
        Default modules first, then the user's, in composition order.
    solver, solver_options, equality_tolerance
        The algorithm's options, copied for this solve.
    started : float
        ``time.perf_counter()`` at the start of the solve.
    """

    def __init__(self, algorithm: Any, system: Any, modules: list[Objective], *, started: float | None = None) -> None:
        self.algorithm = algorithm
        self.system = system
        self.horizon = algorithm.horizon
        self.modules = tuple(modules)
        self.solver = algorithm.solver
        self.solver_options = dict(algorithm.solver_options)
        self.equality_tolerance = algorithm.equality_tolerance
        self.started = time.perf_counter() if started is None else started
        self._memo: dict[str, Any] = {}

    # -- modules --------------------------------------------------------------------
    @property
    def objectives(self) -> list[Objective]:
        return [m for m in self.modules if not isinstance(m, Constraint)]

    @property
    def constraints(self) -> list[Constraint]:
        return [m for m in self.modules if isinstance(m, Constraint)]

    def memo(self, key: str, build: Callable[[], Any]) -> Any:
        """``build()`` once per problem (cached under ``key``)."""
        if key not in self._memo:
            self._memo[key] = build()
        return self._memo[key]

    # -- sizes, without building anything dense ------------------------------------------
    @property
    def map_shapes(self) -> dict[str, tuple[int, int, int]]:
        """``{name: (taps, rows, cols)}`` of the decision maps."""
        return self.memo("map_shapes", lambda: self.algorithm.map_shapes_of(self))

    @property
    def n_entries(self) -> int:
        """Entries of all decision maps (what dense masks hold)."""
        return int(sum(t * r * c for t, r, c in self.map_shapes.values()))

    @property
    def n_variables_estimate(self) -> int:
        """The number of decision variables, counted on sparse supports (no dense mask is built)."""
        return self.memo("n_variables_estimate", lambda: self.algorithm.count_variables(self))

    # -- the parts, built on demand ----------------------------------------------------
    @property
    def masks(self) -> dict[str, np.ndarray]:
        return self.memo("masks", lambda: self.algorithm.build_masks(self))

    @property
    def variables(self) -> Any:
        """The decision variables (built on first use, from :attr:`masks`)."""
        return self.memo("variables", lambda: self.algorithm.make_variables(self))

    @property
    def equalities(self) -> list[tuple[sp.csr_array, np.ndarray]] | None:
        """The constraints' equalities, or ``None`` if some constraint is not an equality."""
        return self.memo("equalities", lambda: collect_equalities(self.variables, self.constraints))

    @property
    def structural_equalities(self) -> list[tuple[sp.csr_array, np.ndarray]]:
        """Equalities the parametrization always adds (IOP: masks on X, W, Z)."""
        return self.memo("structural", lambda: list(self.algorithm.structural_equalities(self)))

    @property
    def all_equalities(self) -> list[tuple[sp.csr_array, np.ndarray]] | None:
        eqs = self.equalities
        return None if eqs is None else [*self.structural_equalities, *eqs]

    def stacked_equalities(self) -> tuple[sp.csr_array, np.ndarray]:
        """All equalities stacked, structurally empty rows dropped (``E v = e``)."""
        def build():
            eqs = self.all_equalities
            if eqs is None:
                raise ValueError("some constraint is not an equality")
            return stack_equalities(eqs, self.variables.n_variables)

        return self.memo("stacked", build)

    @property
    def quadratic(self) -> Any:
        """The composed quadratic objective, or ``None`` if some module has none."""
        def build():
            phi = self.variables
            form = phi.zero_quadratic()
            for module in self.modules:
                form = module.compose_quadratic(phi, form)
                if form is None:
                    return None
            return form

        return self.memo("quadratic", build)

    def __repr__(self) -> str:
        return (f"SynthesisProblem({type(self.algorithm).__name__}, horizon={self.horizon}, "
                f"modules={list(self.modules)!r})")
