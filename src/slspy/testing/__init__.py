"""Conformance checks for user-written components (like scikit-learn's ``check_estimator``).

Run them in your own test suite::

    from slspy.testing import check_system
    check_system(MyPlant())

Each check raises :class:`~slspy.exceptions.ConformanceError` (an
``AssertionError`` too) naming the component and the failed check.
"""

from slspy.testing.checks import check_controller, check_noise, check_system
from slspy.testing.modules import check_constraint, check_objective

__all__ = ["check_system", "check_controller", "check_noise", "check_objective", "check_constraint"]
