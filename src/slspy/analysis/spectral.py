"""Stability of a matrix: the spectral radius and the Schur test, with the unit-circle tolerance."""

from __future__ import annotations

import numpy as np

from slspy._validation import as_matrix, as_real
from slspy.exceptions import DimensionError

__all__ = ["UNIT_CIRCLE_TOL", "spectral_radius", "is_stable"]


def _square(A, name: str) -> np.ndarray:
    """``A`` as a dense, finite, square float matrix (typed errors otherwise)."""
    A = as_matrix(A, name, allow_sparse=True)
    A = A.toarray() if hasattr(A, "toarray") else A
    if A.shape[0] != A.shape[1]:
        raise DimensionError(f"{name} must be square; got shape {A.shape}.")
    return A


#: Eigenvalues within this distance of the unit circle are on it: ``sqrt(eps)``, the accuracy to which double
#: precision resolves a double (defective) eigenvalue. :func:`is_stable`, :func:`h2_norm`, :func:`hinf_norm` and
#: the spectral test of :func:`check_closed_loop_stability` all use it.
UNIT_CIRCLE_TOL = float(np.sqrt(np.finfo(float).eps))


def spectral_radius(A) -> float:
    """Largest eigenvalue modulus of a square matrix (0 for an empty one).

    See Also
    --------
    is_stable : the Schur stability test built on it.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy import analysis
    >>> round(analysis.spectral_radius(np.array([[0.0, 2.0], [-2.0, 0.0]])), 12)  # eigenvalues +-2j
    2.0
    """
    A = _square(A, "A")
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def is_stable(A, *, margin: float = 0.0) -> bool:
    """Whether ``spectral_radius(A) < 1 - margin - UNIT_CIRCLE_TOL`` (Schur stability).

    An eigenvalue within :data:`UNIT_CIRCLE_TOL` of the unit circle is on it, to rounding (an undamped
    oscillator's computed radius is ``1 - 1e-16``, a defective eigenvalue's off by ``1e-8``): not stable.

    See Also
    --------
    spectral_radius : the quantity it tests.
    check_closed_loop_stability : the same test on a plant and a controller.

    Examples
    --------
    An undamped oscillator (eigenvalues on the unit circle) is not stable:

    >>> import numpy as np
    >>> from slspy import analysis
    >>> analysis.is_stable(np.diag([0.5, -0.9])), analysis.is_stable(np.array([[0.0, 1.0], [-1.0, 0.0]]))
    (True, False)
    """
    margin = as_real(margin, "margin")
    return spectral_radius(A) < 1.0 - margin - UNIT_CIRCLE_TOL
