"""Which solve path runs: every path's verdict on a problem, their ranking, and the errors when none can run.

:meth:`~slspy.synthesis.core.algorithm.ModularAlgorithm.plan` and
:meth:`~slspy.synthesis.core.algorithm.ModularAlgorithm.solve` share this module:

1. :func:`verdicts`: for each candidate path (``method=`` narrows them), the algorithm's own filter
   (:meth:`~slspy.synthesis.core.algorithm.ModularAlgorithm.path_filter`), then the path's ``accepts`` and,
   when it accepts, its ``estimate``; a path's hook that raises something other than an slspy error is
   reported as :class:`~slspy.SolverError` (:func:`ask`).
2. :func:`rank`: the accepting paths that fit in memory, in the order ``method="auto"`` tries them: those
   estimated within ``time_limit`` first, then by the path's declared
   :meth:`~slspy.synthesis.core.paths.SolvePath.ranking` (a tier: an exact specialized
   path before the generic one whatever their estimates say), then by estimated seconds, then by registration
   order. Estimates are the paths' own honest predictions; no path's estimate is derived from another's.
3. :func:`check_time_limit` and :func:`no_path_error`: the errors raised before anything runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from slspy._validation import format_bytes
from slspy.exceptions import InvalidValueError, NotSupportedError, ResourceLimitError, SLSpyError, SolverError
from slspy.synthesis.core.paths import Cost, PathDeclined, SolvePath, SolvePlan
from slspy.synthesis.core.problem import SynthesisProblem

__all__ = ["Verdict", "Ranking", "ask", "verdicts", "plan_of", "rank", "check_time_limit", "no_path_error",
           "duration"]


def duration(seconds: float) -> str:
    """``seconds`` in the largest unit that keeps it readable (``"about 3.2 h"``, ``"about 18 days"``)."""
    for unit, size in (("years", 365.25 * 86400.0), ("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= 2 * size:
            return f"about {seconds / size:.3g} {unit}"
    return f"about {seconds:.3g} s"


def ask(path: SolvePath, what: str, call: Any) -> Any:
    """``call()`` for a path's hook; a non-slspy exception from a path is reported as the path's defect."""
    try:
        return call()
    except (SLSpyError, PathDeclined):
        raise
    except Exception as exc:
        raise SolverError(f"solve path {path.name!r}: {what} raised {type(exc).__name__}: {exc}") from exc


@dataclass
class Verdict:
    """One path's answer on one problem: ``reason`` (``None``: it accepts) and ``cost`` (when it accepts).

    ``excluded``: refused by the algorithm's options (``method=``), not by the path itself; ``order``: the
    path's position among the candidates (the last tie-break).
    """

    path: SolvePath
    order: int
    reason: str | None
    excluded: bool
    cost: Cost | None


def verdicts(algorithm: Any, problem: SynthesisProblem, candidates: list[SolvePath]) -> list[Verdict]:
    """Every candidate's :class:`Verdict` on ``problem`` (accepts, then estimate; both checked)."""
    out = []
    for order, path in enumerate(candidates):
        reason = algorithm.path_filter(path)
        excluded = reason is not None
        if not excluded:
            reason = ask(path, "accepts", lambda p=path: p.accepts(problem))
            if reason is not None and not isinstance(reason, str):
                raise InvalidValueError(f"{path!r}.accepts must return None or a reason (str); got {reason!r}.")
        cost = None
        if reason is None:
            cost = ask(path, "estimate", lambda p=path: p.estimate(problem))
            if not isinstance(cost, Cost) or not (cost.seconds >= 0 and cost.memory >= 0):
                raise InvalidValueError(
                    f"{path!r}.estimate must return a Cost with seconds, memory >= 0; got {cost!r}."
                )
        out.append(Verdict(path=path, order=order, reason=reason, excluded=excluded, cost=cost))
    return out


def _key(verdict: Verdict, problem: SynthesisProblem, time_limit: float | None) -> tuple[bool, float, float, int]:
    """Paths estimated within ``time_limit`` first, then by declared rank, estimated seconds, registration."""
    seconds = verdict.cost.seconds  # type: ignore[union-attr]
    rank_of = ask(verdict.path, "ranking", lambda: verdict.path.ranking(problem))
    if isinstance(rank_of, bool) or not isinstance(rank_of, (int, float)):
        raise InvalidValueError(f"{verdict.path!r}.ranking must return a number; got {rank_of!r}.")
    return (time_limit is not None and seconds > time_limit, float(rank_of), seconds, verdict.order)


def plan_of(problem: SynthesisProblem, found: list[Verdict], budget: float, time_limit: float | None) -> SolvePlan:
    """The :class:`~slspy.synthesis.core.paths.SolvePlan` of ``found``: one row per path, in ranking order
    marked by ``rank`` (the position ``method="auto"`` would try it in; ``None`` when it does not accept)."""
    accepted = sorted((v for v in found if v.reason is None), key=lambda v: _key(v, problem, time_limit))
    position = {id(v): k for k, v in enumerate(accepted)}
    rows = []
    for v in found:
        cost = v.cost
        rows.append({"path": v.path.name, "accepted": v.reason is None, "reason": v.reason,
                     "seconds": None if cost is None else cost.seconds,
                     "memory": None if cost is None else cost.memory,
                     "fits": None if cost is None else bool(cost.memory <= budget),
                     "in_time": None if cost is None else bool(time_limit is None or cost.seconds <= time_limit),
                     "rank": position.get(id(v))})
    return SolvePlan(rows)


@dataclass
class Ranking:
    """What :func:`rank` returns: the paths to try in order, and why the others were refused."""

    ranked: list[Verdict]
    rejected: dict[str, str]
    too_big: dict[str, Cost]
    excluded: set[str]


def rank(problem: SynthesisProblem, found: list[Verdict], budget: float, time_limit: float | None) -> Ranking:
    """The accepting paths that fit ``budget`` bytes, in the order ``method="auto"`` tries them."""
    rejected: dict[str, str] = {}
    too_big: dict[str, Cost] = {}
    excluded = {v.path.name for v in found if v.excluded}
    runnable = []
    for v in found:
        if v.reason is not None:
            rejected[v.path.name] = v.reason
            continue
        cost = v.cost
        if cost.memory > budget:  # type: ignore[union-attr]
            too_big[v.path.name] = cost  # type: ignore[assignment]
            hint = ask(v.path, "fit_hint", lambda p=v.path: p.fit_hint(problem, budget))
            rejected[v.path.name] = (f"needs about {format_bytes(cost.memory)} of memory, "  # type: ignore[union-attr]
                                     f"{format_bytes(budget)} available" + (f" ({hint})" if hint else ""))
            continue
        runnable.append(v)
    runnable.sort(key=lambda v: _key(v, problem, time_limit))
    return Ranking(ranked=runnable, rejected=rejected, too_big=too_big, excluded=excluded)


def check_time_limit(ranking: Ranking, time_limit: float | None) -> None:
    """:class:`~slspy.ResourceLimitError` when even the fastest runnable path is estimated above ``time_limit``."""
    if not ranking.ranked or time_limit is None:
        return
    fastest = min(ranking.ranked, key=lambda v: (v.cost.seconds, v.order))  # type: ignore[union-attr]
    seconds = fastest.cost.seconds  # type: ignore[union-attr]
    if seconds > time_limit:
        raise ResourceLimitError(
            f"the fastest solve path that applies ({fastest.path.name}) is estimated to take {duration(seconds)}, "
            f"above time_limit={time_limit:g} s: make the problem smaller (a shorter horizon, fewer "
            "states, a locality constraint or a column-separable objective), or pass time_limit=None to run "
            "it anyway."
        )


def no_path_error(method: str | SolvePath, rejected: dict[str, str], too_big: dict[str, Cost], budget: float,
                  excluded: set[str]) -> Exception:
    """The error when no path could run: what each refused path said, and what to change."""
    reasons = "; ".join(f"{name}: {why}" for name, why in rejected.items() if name not in excluded)
    chosen = isinstance(method, SolvePath) or method != "auto"
    label = method.name if isinstance(method, SolvePath) else method
    if too_big and chosen:
        return ResourceLimitError(
            f"method={label!r} does not fit in memory ({format_bytes(budget)} available): {reasons}. Make "
            "the problem smaller (a shorter horizon, fewer states), let another path run (method='auto'), "
            "or raise memory_limit= if more memory is really available."
        )
    if too_big:
        reasons = "; ".join(f"{name}: {why}" for name, why in rejected.items())
        return ResourceLimitError(
            f"no solve path fits in memory ({format_bytes(budget)} available): {reasons}. Make the problem "
            "smaller (a shorter horizon, fewer states), or let a column path apply (the reasons above say "
            "why each was refused: a locality constraint, a diagonal B1 B1', only column-separable modules, "
            "decomposition not False), or raise memory_limit= if more memory is really available."
        )
    if chosen:
        return NotSupportedError(f"method={label!r} cannot solve this problem: {reasons}.")
    return NotSupportedError(f"no solve path applies to this problem: {reasons}.")
