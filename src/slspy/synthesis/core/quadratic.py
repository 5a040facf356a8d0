r"""Quadratic objectives for the direct (KKT) solve paths: one protocol, two representations.

Every quadratic objective the direct paths solve implements the same small
protocol (:class:`QuadraticObjective`): ``zero_like``, ``plus``, ``scaled``,
``value(v)`` and ``normal_equations(n) -> (H, g)`` with

.. math:: f(v) = \tfrac12 v^\top H v - g^\top v + \text{const},

so that a module's ``compose_quadratic(phi, h)`` is written once whatever the
representation: ``h.plus(term)``. SLS builds a :class:`QuadraticForm` (a sum
of sparse least-squares terms, which keeps localized problems sparse); IOP a
:class:`GramForm` (a dense Gram matrix computed by FFT).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module

la = lazy_module("scipy.linalg")

__all__ = ["QuadraticObjective", "QuadraticForm", "GramForm", "largest_curvature"]


@runtime_checkable
class QuadraticObjective(Protocol):
    """What a quadratic objective offers the direct solve paths."""

    def zero_like(self) -> QuadraticObjective: ...

    def plus(self, other: Any) -> QuadraticObjective: ...

    def scaled(self, alpha: float) -> QuadraticObjective: ...

    def value(self, v: np.ndarray) -> float: ...

    def normal_equations(self, n: int) -> tuple[Any, np.ndarray]: ...


@dataclass
class QuadraticForm:
    """``sum_i weight_i * ||M_i v - c_i||^2`` — an objective the direct (KKT) path can solve.

    ``terms`` is a list of ``(weight, M, c)`` with ``M`` sparse and ``c`` a vector.

    See Also
    --------
    slspy.iop.GramForm : the dense form of the IOP path.
    slspy.sls.ColumnObjective : the form of the column paths.

    Examples
    --------
    ``2 ||M v - c||^2`` with ``M = I``, ``c = (1, 0)`` at ``v = (1, 1)``:

    >>> import numpy as np
    >>> import scipy.sparse as sp
    >>> from slspy.sls import QuadraticForm
    >>> QuadraticForm([(2.0, sp.csr_array(np.eye(2)), np.array([1.0, 0.0]))]).value(np.ones(2))
    2.0
    """

    terms: list[tuple[float, sp.csr_array, np.ndarray]] = field(default_factory=list)

    def zero_like(self) -> QuadraticForm:
        return QuadraticForm()

    def scaled(self, alpha: float) -> QuadraticForm:
        return QuadraticForm([(alpha * w, m, c) for w, m, c in self.terms])

    def plus(self, other: QuadraticForm) -> QuadraticForm:
        return QuadraticForm(self.terms + other.terms)

    def value(self, v: np.ndarray) -> float:
        return float(sum(w * np.sum((m @ v - c) ** 2) for w, m, c in self.terms))

    def normal_equations(self, n: int) -> tuple[sp.csr_array, np.ndarray]:
        """``(H, g)`` with ``H = 2 sum w M'M`` (sparse) and ``g = 2 sum w M'c``."""
        H = sp.csr_array((n, n))
        g = np.zeros(n)
        for w, M, c in self.terms:
            H = H + (2.0 * w) * (M.T @ M)
            g = g + (2.0 * w) * (M.T @ c)
        return sp.csr_array(H), g

    def expression(self, variable: Any) -> Any:
        """The same objective as a cvxpy expression in ``variable``."""
        import cvxpy as cp

        out: Any = 0
        for w, M, c in self.terms:
            H = sp.csc_array(M.T @ M)
            out = out + w * (cp.quad_form(variable, H, assume_PSD=True) - 2.0 * (M.T @ c) @ variable + float(c @ c))
        return out


@dataclass
class GramForm:
    """``v'Hv + 2 g'v + c0``: a quadratic objective held by its (dense) Gram matrix.

    See Also
    --------
    slspy.iop.compose_gram : how objectives add their terms.
    slspy.sls.QuadraticForm : the sparse form of the SLS side.

    Examples
    --------
    ``v'Hv + 2 g'v + c0`` at ``v = (1, 1)`` with ``H = 2I``, ``g = (1, 0)``, ``c0 = 3``:

    >>> import numpy as np
    >>> from slspy.iop import GramForm
    >>> GramForm(H=2 * np.eye(2), g=np.array([1.0, 0.0]), c0=3.0).value(np.ones(2))
    9.0
    """

    H: np.ndarray
    g: np.ndarray
    c0: float = 0.0

    @classmethod
    def zero(cls, n: int) -> GramForm:
        return cls(np.zeros((n, n)), np.zeros(n), 0.0)

    def zero_like(self) -> GramForm:
        return GramForm.zero(self.H.shape[0])

    def plus(self, other: GramForm) -> GramForm:
        return GramForm(self.H + other.H, self.g + other.g, self.c0 + other.c0)

    def scaled(self, alpha: float) -> GramForm:
        return GramForm(alpha * self.H, alpha * self.g, alpha * self.c0)

    def value(self, v: np.ndarray) -> float:
        return float(v @ self.H @ v + 2 * self.g @ v + self.c0)

    def normal_equations(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(2 H, -2 g)`` (dense)."""
        return 2.0 * self.H, -2.0 * self.g

    def expression(self, phi: Any) -> Any:
        """The same objective as a cvxpy expression ``||U v + b||^2 + offset`` (``U'U = H``)."""
        import cvxpy as cp

        n = self.H.shape[0]
        try:
            U = la.cholesky(self.H + 1e-14 * np.trace(self.H) / max(n, 1) * np.eye(n), lower=False)
            b = la.solve_triangular(U, self.g, trans="T", lower=False)
        except la.LinAlgError:
            lam, V = la.eigh(self.H)
            keep = lam > 1e-12 * max(lam.max(initial=0.0), 1.0)
            U = np.sqrt(lam[keep])[:, None] * V[:, keep].T
            b = (V[:, keep].T @ self.g) / np.sqrt(lam[keep])
        offset = self.c0 - float(b @ b)
        if U.shape[0] == 0:  # H = 0: a constant (a blind objective, which the algorithm warns about)
            return cp.Constant(offset) + 0.0 * cp.sum(phi.variable[:n]) if n else cp.Constant(offset)
        return cp.sum_squares(U @ phi.variable[:n] + b) + offset


def largest_curvature(form: QuadraticObjective, n: int, scale: np.ndarray | None = None) -> float:
    """The largest diagonal entry of the Hessian of ``form`` in the variables ``y = v / scale``.

    That is ``max_i scale_i^2 H_ii`` (for a positive semi-definite ``H``, also
    its largest entry): the objective's size on balanced variables, by which a
    solver's objective can be normalized. A :class:`QuadraticForm` is read term
    by term (no product ``M'M`` is formed).
    """
    if isinstance(form, QuadraticForm):
        diag = np.zeros(n)
        for w, M, _ in form.terms:
            M = sp.csr_array(M)
            diag += 2.0 * w * np.asarray(M.multiply(M).sum(axis=0)).ravel()[:n]
    else:
        H, _ = form.normal_equations(n)
        diag = np.asarray(H.diagonal() if sp.issparse(H) else np.diagonal(H), dtype=float)[:n].copy()
    if scale is not None:
        diag[: scale.size] *= np.asarray(scale, dtype=float)[:n] ** 2
    return float(np.abs(diag).max(initial=0.0))
