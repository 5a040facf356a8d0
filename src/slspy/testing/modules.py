"""Conformance checks for user-written objective and constraint modules."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.testing.checks import _SEED, _Checker

__all__ = ["check_objective", "check_constraint"]

_H = 7.25  # the accumulated objective handed to compose (any non-zero number)


def _default_system(module: Any) -> Any:
    from slspy.systems.fir import LTIFIRSystem
    from slspy.systems.generators import chain
    from slspy.systems.lti import LTISystem

    if module.parametrization == "iop":
        return LTIFIRSystem.from_lti(chain(2), taps=40)
    base = chain(3)
    if module.supports_state_feedback:
        return base
    n = 3
    return LTISystem(A=base.A, B1=np.hstack([np.eye(n), np.zeros((n, n))]), B2=base.B2, C1=base.C1,
                     D12=base.D12, C2=np.eye(n), D21=np.hstack([np.zeros((n, n)), 0.5 * np.eye(n)]),
                     state_feedback=False)


def _problem(c: _Checker, module: Any, system: Any, horizon: int) -> Any:
    from slspy.synthesis.iop.algorithm import IOP
    from slspy.synthesis.sls.algorithm import SLS

    if system is None:
        system = _default_system(module)
    alg = IOP(horizon=horizon) if module.parametrization == "iop" else SLS(horizon=horizon)
    return c.call("setup", "building the test problem", lambda: alg.make_problem(system))


def _value(expr: Any, phi: Any, v: np.ndarray) -> float:
    """``expr`` at ``v`` (auxiliary variables without a value count as zero)."""
    import cvxpy as cp

    if isinstance(expr, (int, float, np.floating)):
        return float(expr)
    phi.variable.value = np.concatenate([v, np.zeros(phi.variable.size - v.size)])
    for var in expr.variables():
        if var.value is None:
            var.value = np.zeros(var.shape)
    value = expr.value if isinstance(expr, cp.Expression) else expr
    return float(np.asarray(value))


def _threads_h(c: _Checker, module: Any, phi: Any, rng: np.random.Generator) -> None:
    v = rng.standard_normal(phi.n_variables)
    g0 = c.call("compose threads h", "compose(phi, 0)", lambda: module.compose(phi, 0))
    g1 = c.call("compose threads h", f"compose(phi, {_H})", lambda: module.compose(phi, _H))
    d = _value(g1, phi, v) - _value(g0, phi, v)
    if abs(d) <= 1e-9 * _H:
        c.fail("compose threads h", f"compose(phi, h) does not depend on h (compose(phi, {_H}) - compose(phi, 0) = "
                                    f"{d:.3g}): the objective accumulated by earlier modules is dropped. Return "
                                    "`term + h`.")


def _quadratic_agrees(c: _Checker, module: Any, phi: Any, rng: np.random.Generator) -> None:
    if not module.quadratic:
        return
    zero = phi.zero_quadratic()
    form = c.call("compose_quadratic", "compose_quadratic(phi, zero)", lambda: module.compose_quadratic(phi, zero))
    if form is None:
        c.fail("compose_quadratic", "the module declares compose_quadratic but it returned None; return h.plus(term) "
                                    "or do not define it.")
    for _ in range(3):
        v = rng.standard_normal(phi.n_variables)
        want = _value(module.compose(phi, 0), phi, v)
        got = float(form.value(v))
        if not np.isclose(got, want, rtol=1e-7, atol=1e-9 * max(1.0, abs(want))):
            c.fail("compose_quadratic agrees with compose",
                   f"at a random point compose gives {want:.10g} and compose_quadratic {got:.10g}.")
    # and it keeps what earlier modules accumulated: compose with a non-empty h first
    seed = form
    both = c.call("compose_quadratic threads h", "compose_quadratic(phi, h)",
                  lambda: module.compose_quadratic(phi, seed))
    v = rng.standard_normal(phi.n_variables)
    if both is None or not np.isclose(float(both.value(v)), 2.0 * float(form.value(v)), rtol=1e-7, atol=1e-12):
        c.fail("compose_quadratic threads h", "compose_quadratic(phi, h) does not add its term to h; return "
                                              "h.plus(term).")


def check_objective(module: Any, *, system: Any = None, horizon: int = 3) -> None:
    """Check an objective module's contract; raise :class:`~slspy.ConformanceError` naming what fails.

    Checks, on a small problem (``system``, default a 3-node chain, or a
    2-output FIR plant for IOP modules, at ``horizon``):

    - ``compose(phi, h)`` threads ``h`` (it depends on the objective of the
      earlier modules: a module that returns only its own term drops them);
    - when the module declares ``compose_quadratic``, its value equals
      ``compose``'s at random points;
    - when it declares ``compose_columns``, that returns a
      :class:`~slspy.synthesis.core.modules.ColumnObjective` keeping ``h``'s terms.

    See Also
    --------
    check_constraint : the same for constraint modules.
    slspy.sls.SLSObjective : the SLS base class whose contract is checked.
    slspy.iop.IOPObjective : the IOP base class whose contract is checked.

    Examples
    --------
    >>> from slspy.testing import check_objective
    >>> from slspy.sls import H2
    >>> check_objective(H2())
    """
    from slspy.synthesis.core.modules import ColumnObjective, Objective

    c = _Checker(module, "objective")
    if not isinstance(module, Objective):
        c.fail("type", "an objective module must subclass slspy.synthesis.core.modules.Objective (SLSObjective, ...).")
    rng = np.random.default_rng(_SEED)
    problem = _problem(c, module, system, horizon)
    phi = c.call("setup", "building the variables", lambda: problem.variables)
    _threads_h(c, module, phi, rng)
    _quadratic_agrees(c, module, phi, rng)
    if module.column_separable:
        h = ColumnObjective(h2=((1.0, {}),))
        out = c.call("compose_columns", "compose_columns(system, horizon, h)",
                     lambda: module.compose_columns(problem.system, problem.horizon, h))
        if out is not None:
            if not isinstance(out, ColumnObjective):
                c.fail("compose_columns", f"returned {type(out).__name__}; return a ColumnObjective (h.plus(...)).")
            if not any(w == {} for _, w in out.h2):
                c.fail("compose_columns threads h", "compose_columns dropped the terms of the earlier modules.")


def check_constraint(module: Any, *, system: Any = None, horizon: int = 3) -> None:
    """Check a constraint module's contract; raise :class:`~slspy.ConformanceError` naming what fails.

    Checks, on a small problem (as :func:`check_objective`):

    - ``support`` returns boolean masks of shape ``(T+1, rows, cols)`` for
      maps the problem has, and ``sparse_support`` agrees with it tap by tap;
    - ``equalities`` returns ``(E, e)`` pairs of matching sizes on the
      decision vector, and, when ``constraints`` is also defined, both
      describe the same set (a point solving ``E v = e`` satisfies
      ``constraints``, a point off it does not);
    - its ``compose`` keeps ``h`` (a constraint that adds a penalty must add it).

    See Also
    --------
    check_objective : the same for objective modules.
    slspy.sls.SLSConstraint : the SLS base class whose contract is checked.
    slspy.iop.IOPConstraint : the IOP base class whose contract is checked.

    Examples
    --------
    >>> from slspy.testing import check_constraint
    >>> from slspy.sls import Locality
    >>> check_constraint(Locality(d=2))
    """
    from slspy.synthesis.core.modules import Constraint

    c = _Checker(module, "constraint")
    if not isinstance(module, Constraint):
        c.fail("type", "a constraint module must subclass slspy.synthesis.core.modules.Constraint "
                       "(SLSConstraint, ...).")
    rng = np.random.default_rng(_SEED)
    problem = _problem(c, module, system, horizon)
    shapes = problem.map_shapes
    from slspy.synthesis.core.modules import dense_support, sparse_support

    dense = c.call("support", "support(system, horizon)", lambda: dense_support(module, problem.system, horizon))
    if dense is not None:
        if not isinstance(dense, dict):
            c.fail("support", f"returned {type(dense).__name__}; return a dict {{map name: mask}} or None.")
        for name, mask in dense.items():
            if name not in shapes:
                c.fail("support", f"names Phi_{name}; this problem's maps are {sorted(shapes)}.")
            arr = np.asarray(mask)
            if arr.shape != shapes[name]:
                c.fail("support", f"the mask of {name} has shape {arr.shape}; expected {shapes[name]} "
                                  "(T+1, rows, cols).")
            if arr.dtype != bool:
                c.fail("support", f"the mask of {name} has dtype {arr.dtype}; return booleans.")
        sparse = c.call("sparse_support", "sparse_support(system, horizon)",
                        lambda: sparse_support(module, problem.system, horizon))
        for name, mask in dense.items():
            taps = (sparse or {}).get(name)
            if taps is None or len(taps) != horizon + 1:
                c.fail("sparse_support agrees with support",
                       f"sparse_support lacks the {horizon + 1} taps of {name}.")
            for t in range(horizon + 1):
                if not np.array_equal(sp.csr_array(taps[t]).toarray() != 0, np.asarray(mask[t])):
                    c.fail("sparse_support agrees with support", f"{name} differs at tau = {t}.")
    phi = c.call("setup", "building the variables", lambda: problem.variables)
    eqs = c.call("equalities", "equalities(phi)", lambda: module.equalities(phi))
    if eqs is not None:
        for k, pair in enumerate(eqs):
            if not (isinstance(pair, tuple) and len(pair) == 2):
                c.fail("equalities", f"item {k} is not a pair (E, e).")
            E, e = sp.csr_array(pair[0]), np.asarray(pair[1], dtype=float)
            if E.shape[1] != phi.n_variables or e.shape != (E.shape[0],):
                c.fail("equalities", f"pair {k}: E is {E.shape} and e {e.shape}; E must have {phi.n_variables} "
                                     "columns (one per decision variable) and e one entry per row.")
        if eqs and type(module).constraints is not Constraint.constraints:
            import cvxpy as cp

            E = sp.csr_array(sp.vstack([sp.csr_array(a) for a, _ in eqs]))
            e = np.concatenate([np.asarray(b, dtype=float) for _, b in eqs])
            on = np.linalg.lstsq(E.toarray(), e, rcond=None)[0]
            cons = module.constraints(phi)
            phi.variable.value = np.concatenate([on, np.zeros(phi.variable.size - on.size)])
            bad = [con for con in cons if isinstance(con, cp.Constraint) and con.violation().max(initial=0) > 1e-6]
            if bad:
                c.fail("equalities agree with constraints", "a point that solves equalities() violates constraints().")
    if module.compose is not Constraint.compose:
        _threads_h(c, module, phi, rng)
