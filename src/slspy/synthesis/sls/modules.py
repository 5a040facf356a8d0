"""Base classes of SLS objective and constraint modules.

They are the synthesis core's :class:`~slspy.synthesis.core.modules.Objective`
and :class:`~slspy.synthesis.core.modules.Constraint` for the SLS
parametrization (``parametrization = "sls"``): the objective is composed as
in the paper, ``g = g3(Phi, g2(Phi, g1(Phi, 0)))``, and ``phi`` is an
:class:`~slspy.synthesis.sls.maps.SLSVariables`. See the core module for the
hooks a subclass overrides and the capabilities it declares.
"""

from __future__ import annotations

from slspy.synthesis.core.modules import ColumnObjective, Constraint, Objective, Weighted
from slspy.synthesis.core.quadratic import QuadraticForm

__all__ = ["SLSObjective", "SLSConstraint", "QuadraticForm", "Weighted", "ColumnObjective"]


class SLSObjective(Objective):
    """An SLS objective module: ``compose(phi, h)`` returns ``g_i(Phi, h)`` on the SLS maps.

    What a subclass overrides: ``compose(phi, h)`` (required), and optionally
    ``compose_quadratic(phi, h)`` (the direct KKT paths: ``h`` is a
    :class:`QuadraticForm`), ``compose_columns(system, horizon, h)`` (the
    column paths), ``report(phi)``, ``preferred_solver(phi)``; class flags
    ``supports_state_feedback`` / ``supports_output_feedback``. See
    :class:`~slspy.synthesis.core.modules.Objective`.

    A direct subclass is generic (``parametrization = None``: usable with any
    algorithm whose variables it reads) unless it declares
    ``parametrization = "sls"``, as every built-in SLS module does; IOP then
    refuses it before building anything.

    See Also
    --------
    SLSConstraint : the constraint base class.
    slspy.iop.IOPObjective : the IOP counterpart.
    slspy.testing.check_objective : checks a subclass's contract.

    Examples
    --------
    >>> import slspy
    >>> from slspy.testing import check_objective
    >>> isinstance(slspy.sls.H2(), slspy.sls.SLSObjective), check_objective(slspy.sls.H2()) is None
    (True, True)
    """


class SLSConstraint(SLSObjective, Constraint):
    """An SLS constraint module: ``support``, ``constraints``, ``equalities`` (all optional).

    See :class:`~slspy.synthesis.core.modules.Constraint`. A constraint that
    declares only ``support()`` keeps every solve path, including the column
    decomposition.

    See Also
    --------
    SLSObjective : the objective base class.
    slspy.iop.IOPConstraint : the IOP counterpart.
    slspy.testing.check_constraint : checks a subclass's contract.

    Examples
    --------
    >>> import slspy
    >>> from slspy.testing import check_constraint
    >>> locality = slspy.sls.Locality(d=2)
    >>> isinstance(locality, slspy.sls.SLSConstraint), check_constraint(locality) is None
    (True, True)
    """
