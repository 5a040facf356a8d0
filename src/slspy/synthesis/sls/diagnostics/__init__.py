"""Why an SLS problem is infeasible, and the smallest feasible locality: tests on the achievability equations.

=========================  ==================================================================
:mod:`.equations`          labelled achievability equations on given supports (on the kernel,
                           :mod:`slspy.synthesis.core.achievability`)
:mod:`.rank`               rank tests: dense SVDs, sparse least squares, the sweep over ``tau``,
                           the first failing column
:mod:`.results`            :class:`LocalityFailure`, :class:`LocalityFeasibility`
:mod:`.messages`           the sentences naming an equation or a mode
:mod:`.feasibility`        :func:`locality_feasibility`: the smallest feasible ``d``
:mod:`.explain`            :func:`explain`: the message of an infeasible solve
=========================  ==================================================================

The imports run one way, in the order of the table; the SLS algorithm calls
:func:`explain` and :func:`failing_line`, and nothing here imports the algorithm.
The controllability tests (uncontrollable modes, deadbeat index) live in
:mod:`slspy.systems.controllability` (re-exported by :mod:`slspy.analysis`).
"""

from slspy.synthesis.core.achievability import column_equations
from slspy.synthesis.sls.diagnostics.explain import explain, failing_line
from slspy.synthesis.sls.diagnostics.feasibility import (
    DENSE_MAX_STATES,
    locality_feasibility,
    locality_test,
    smallest_feasible_locality,
)
from slspy.synthesis.sls.diagnostics.rank import achievability_consistent, first_failing_column
from slspy.synthesis.sls.diagnostics.results import LocalityFailure, LocalityFeasibility

__all__ = [
    "explain",
    "failing_line",
    "first_failing_column",
    "column_equations",
    "locality_feasibility",
    "smallest_feasible_locality",
    "locality_test",
    "achievability_consistent",
    "LocalityFailure",
    "LocalityFeasibility",
    "DENSE_MAX_STATES",
]
