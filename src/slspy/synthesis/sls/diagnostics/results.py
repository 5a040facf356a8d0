"""The results of the locality feasibility tests: where the achievability equations fail, and the smallest ``d``."""

from __future__ import annotations

from dataclasses import dataclass

from slspy.exceptions import InvalidValueError

__all__ = ["LocalityFailure", "LocalityFeasibility"]

_SIDES = ("column", "row", "coupled")


@dataclass(frozen=True)
class LocalityFailure:
    """Where the achievability equations fail for one locality ``d``.

    Attributes
    ----------
    d : int
        The locality radius that fails.
    side : {"column", "row", "coupled"}
        ``"column"``: column ``index`` of ``(Phi_x, Phi_u)`` (state feedback) or
        of ``[Phi_xx; Phi_ux]`` (output feedback, the first achievability
        equation) has no solution on its support alone. ``"row"``: row ``index``
        of ``[Phi_xx, Phi_xy]`` (output feedback, the second equation) has
        none. ``"coupled"``: every such column and row is feasible alone but
        the coupled output-feedback system is not; ``index`` is then the column
        (first two equations) or row (last two) of an equation that cannot
        hold (the first the sweep over ``tau`` cannot meet, or the worst at the
        least-squares point), as ``equation`` says.
    index : int
        The column or row.
    tau, node : int
        The equation block ``tau`` (``0..T``) and the node (row of the column
        equation, column of the row equation) that cannot hold.
    equation : str
        That equation in words, e.g. ``"Phi_x[3] = A Phi_x[2] + B2 Phi_u[2] at node 4"``.
    output_feedback : bool
        Whether these are the output-feedback equations.

    See Also
    --------
    LocalityFeasibility : holds one.
    locality_feasibility : the search.

    Examples
    --------
    Why ``d = 2`` fails for the chain:

    >>> import slspy
    >>> from slspy.sls import locality_feasibility
    >>> failure = locality_feasibility(slspy.systems.chain(6), horizon=6, comm_speed=2, act_delay=1).failing_below
    >>> failure.d, failure.side, failure.output_feedback
    (2, 'column', False)
    >>> failure.equation.startswith("Phi_x[")
    True
    """

    d: int
    side: str
    index: int
    tau: int
    node: int
    equation: str
    output_feedback: bool

    def __post_init__(self) -> None:
        if self.side not in _SIDES:
            raise InvalidValueError(f"side must be one of {_SIDES}; got {self.side!r}.")

    def describe(self) -> str:
        """One sentence naming the failing column or row and its equation."""
        if self.side == "coupled":
            return (f"with d = {self.d} every column and row is feasible alone, but the coupled output-feedback "
                    f"equations are not ({self.equation} cannot hold)")
        return f"with d = {self.d}, {self.what} has no solution: {self.equation} cannot hold"

    @property
    def what(self) -> str:
        """The failing column or row in words."""
        if self.side == "row":
            return f"row {self.index} of [Phi_xx, Phi_xy] (the second achievability equation)"
        if self.output_feedback:
            return f"column {self.index} of [Phi_xx; Phi_ux] (the first achievability equation)"
        return f"column {self.index} of Phi_x/Phi_u (the response to a disturbance at node {self.index})"

@dataclass(frozen=True)
class LocalityFeasibility:
    """The result of :func:`locality_feasibility`.

    Attributes
    ----------
    d : int
        The smallest feasible locality radius.
    failing_below : LocalityFailure or None
        Why ``d - 1`` fails (``None`` when ``d = 1``).
    tested : tuple of (int, bool)
        Every ``(d, feasible)`` tested, in order.
    saturation : int
        The ``d`` beyond which the supports no longer change (graphs with all
        self-loops; ``d_max`` otherwise).
    search : {"bisection", "scan"}
        Galloping plus bisection (state feedback with nested supports) or an
        increasing scan (output feedback, or supports not nested in ``d``).
    output_feedback : bool
        Whether the output-feedback equations were tested.

    See Also
    --------
    locality_feasibility : returns one.
    LocalityFailure : why ``d - 1`` fails.

    Examples
    --------
    The radius found is the smallest for which the synthesis itself solves:

    >>> import slspy
    >>> from slspy.exceptions import InfeasibleError
    >>> from slspy.sls import H2, SLS, Locality, locality_feasibility
    >>> plant = slspy.systems.chain(6)
    >>> result = locality_feasibility(plant, horizon=6, comm_speed=2, act_delay=1)
    >>> def solves(d):
    ...     try:
    ...         (SLS(horizon=6) + H2() + Locality(d=d, comm_speed=2, act_delay=1)).solve(plant)
    ...     except InfeasibleError:
    ...         return False
    ...     return True
    >>> result.d, solves(result.d), solves(result.d - 1)
    (3, True, False)
    """

    d: int
    failing_below: LocalityFailure | None
    tested: tuple[tuple[int, bool], ...]
    saturation: int
    search: str
    output_feedback: bool

    def __post_init__(self) -> None:
        if self.d < 1 or (self.failing_below is None) != (self.d == 1):
            raise InvalidValueError(f"a LocalityFeasibility needs d >= 1 and a failure below d > 1; got d = {self.d}.")
