"""Decision variables of an FIR synthesis problem, parametrized on their support (shared by SLS and IOP).

Every closed-loop map ``Phi`` is an FIR array of shape ``(T+1, rows, cols)``
whose index ``tau`` is the coefficient of ``z^-tau``. Only the entries that the
support masks allow are decision variables: they are stacked in one vector
``v`` (one cvxpy Variable for the whole problem) and each map is a sparse
linear image of it, ``vec(Phi) = S v`` with ``vec`` in C order over
``(tau, row, col)``. Modules build their terms as sparse matrices acting on
``v`` (see :meth:`SLSVariables.linear`), which keeps problem construction
vectorized: no per-entry Python loops and no equality per forbidden entry.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import DimensionError, InvalidValueError

if TYPE_CHECKING:  # cvxpy is imported on first use
    import cvxpy as cp

__all__ = ["FIRMapVariable", "FIRVariables"]


def _as_op(matrix: Any, size: int) -> sp.csr_array:
    """A sparse operator; ``None`` is the identity of ``size``."""
    if matrix is None:
        return sp.identity(size, format="csr")
    return sp.csr_array(matrix)


@dataclass(frozen=True, eq=False)
class FIRMapVariable:
    """One FIR closed-loop map inside the decision vector.

    Attributes
    ----------
    name : str
        ``"x"``, ``"u"`` (state feedback) or ``"xx"``, ``"ux"``, ``"xy"``, ``"uy"``.
    mask : ndarray of bool, shape ``(T+1, rows, cols)``
        Allowed entries; the others are structurally zero.
    offset : int
        Position of this map's first variable in the decision vector.

    See Also
    --------
    slspy.sls.SLSVariables : the maps of one problem.

    Examples
    --------
    ``Phi_u`` follows ``Phi_x`` in the decision vector:

    >>> import numpy as np
    >>> import slspy
    >>> full = np.ones((4, 4, 4), dtype=bool)
    >>> phi = slspy.sls.SLSVariables(slspy.systems.chain(4), 3, {"x": full, "u": full})
    >>> phi["x"].offset, phi["u"].offset, phi["u"].shape, phi.n_variables
    (0, 64, (4, 4, 4), 128)
    """

    name: str
    mask: np.ndarray
    offset: int
    n_total: int

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.mask.shape  # type: ignore[return-value]

    @property
    def size(self) -> int:
        """Number of decision variables (allowed entries)."""
        return int(self._flat.size)

    @property
    def _flat(self) -> np.ndarray:
        flat = self.__dict__.get("_flat_cache")
        if flat is None:
            flat = np.flatnonzero(self.mask.ravel())
            object.__setattr__(self, "_flat_cache", flat)
        return flat

    def selector(self) -> sp.csr_array:
        """``S`` with ``vec(Phi) = S v`` (shape ``((T+1)*rows*cols, n_total)``)."""
        cached = self.__dict__.get("_selector_cache")
        if cached is None:
            rows = self._flat
            cols = self.offset + np.arange(rows.size)
            cached = sp.csr_array(
                (np.ones(rows.size), (rows, cols)), shape=(self.mask.size, self.n_total)
            )
            object.__setattr__(self, "_selector_cache", cached)
        return cached

    def transform(self, left: Any = None, right: Any = None, *, shift: int = 0) -> sp.csr_array:
        """Sparse ``M`` with ``M v = vec([L Phi[tau + shift] R for tau = 0..T])``.

        Coefficients with ``tau + shift`` outside ``0..T`` are zero; ``None``
        for ``left``/``right`` is the identity.
        """
        taps, rows, cols = self.shape
        L = _as_op(left, rows)
        R = _as_op(right, cols)
        if L.shape[1] != rows or R.shape[0] != cols:
            raise DimensionError(
                f"cannot form L Phi_{self.name} R: Phi_{self.name}[tau] is {rows}x{cols}, "
                f"L is {L.shape}, R is {R.shape}."
            )
        # Entry (tau, i, j) of Phi contributes L[a, i] R[j, b] to entry (a, b) of
        # block tau - shift: expand each allowed entry over the non-zeros of
        # column i of L and row j of R (no kron, no per-entry Python loop).
        flat = self._flat
        tau, ij = np.divmod(flat, rows * cols)
        i, j = np.divmod(ij, cols)
        out_tau = tau - shift
        keep = (out_tau >= 0) & (out_tau < taps)
        var = self.offset + np.flatnonzero(keep)
        i, j, out_tau = i[keep], j[keep], out_tau[keep]
        a_rows, b_cols = L.shape[0], R.shape[1]
        Lc = sp.csc_array(L)
        Rr = sp.csr_array(R)
        (var, out_tau, j), a, la = _expand((var, out_tau, j), i, Lc)
        (var, out_tau, a, la), b, rb = _expand((var, out_tau, a, la), j, Rr)
        row_idx = out_tau * (a_rows * b_cols) + a * b_cols + b
        return sp.csr_array((la * rb, (row_idx, var)), shape=(taps * a_rows * b_cols, self.n_total))


def _expand(carry, key, compressed):
    """Repeat entries over the stored elements of slice ``key`` of a CSC/CSR matrix.

    ``carry`` is a tuple of per-entry arrays, repeated alongside. Returns
    ``(carry, index, value)`` with one row per (entry, element): ``index`` is
    the element's row (CSC) or column (CSR) and ``value`` its value.
    """
    start = compressed.indptr[key]
    count = compressed.indptr[key + 1] - start
    total = int(count.sum())
    owner = np.repeat(np.arange(key.size), count)
    first = np.cumsum(count) - count
    pos = np.repeat(start, count) + (np.arange(total) - np.repeat(first, count))
    return tuple(c[owner] for c in carry), compressed.indices[pos], compressed.data[pos]


class FIRVariables:
    """The maps of one synthesis problem, handed to every objective and constraint.

    ``phi["x"]`` etc. are :class:`FIRMapVariable`; :attr:`variable` is the one
    cvxpy Variable (the decision vector ``v``, created on first use, so that
    the direct paths never import cvxpy); :attr:`system` and :attr:`horizon`
    are the problem's plant and ``T``. After a solve, :meth:`value` returns
    the numerical maps. One instance belongs to one solve: nothing in it is
    shared between solves.

    Subclasses (:class:`~slspy.synthesis.sls.maps.SLSVariables`,
    :class:`~slspy.synthesis.iop.variables.IOPVariables`) add the
    parametrization's own views; :attr:`parametrization` names it.
    """

    #: Which parametrization's maps these are (``"sls"``, ``"iop"``); modules declare the same.
    parametrization: str | None = None

    def __init__(self, system: Any, horizon: int, masks: dict[str, np.ndarray]) -> None:
        self.system = system
        self.horizon = horizon
        total = int(sum(int(m.sum()) for m in masks.values()))
        self.n_variables = total
        self.maps: dict[str, FIRMapVariable] = {}
        offset = 0
        for name, mask in masks.items():
            mask = np.ascontiguousarray(mask, dtype=bool)
            mask.flags.writeable = False
            self.maps[name] = FIRMapVariable(name=name, mask=mask, offset=offset, n_total=total)
            offset += int(mask.sum())
        self._variable: cp.Variable | None = None
        self._scale: np.ndarray | None = None
        self._balanced: cp.Variable | None = None
        self._value: np.ndarray | None = None
        self.auxiliary_constraints: list[cp.Constraint] = []

    @property
    def variable(self) -> cp.Variable:
        """The cvxpy decision vector ``v`` (created on first use).

        After :meth:`scale_variables` it is the expression ``c * y`` of a
        balanced variable ``y``; modules use it the same way either way.
        """
        if self._variable is None:
            import cvxpy as cp

            y = cp.Variable(max(self.n_variables, 1), name="phi")
            self._balanced = y
            if self._scale is None:
                self._variable = y
            else:
                c = np.ones(max(self.n_variables, 1))
                c[: self._scale.size] = self._scale
                self._variable = cp.multiply(c, y)
        return self._variable

    def scale_variables(self, scale: np.ndarray | None) -> None:
        """Let the conic solver see ``y = v / scale`` (positive factors), before anything uses :attr:`variable`.

        Balancing the variables (for example input maps of size ``1e8`` on a
        plant with ``B2 = 1e-8 I``) keeps a conic solver's feasibility and
        optimality tests meaningful; the problem itself is unchanged.
        """
        if self._variable is not None:
            raise InvalidValueError("scale_variables() must be called before the cvxpy variable is first used.")
        self._scale = None if scale is None else np.asarray(scale, dtype=float)

    def unit_scale(self) -> np.ndarray | None:
        """The natural size of each variable from the plant's units (positive), or ``None`` (all alike).

        A hook for parametrizations: the solve paths start the equilibration of
        the equations from it (:func:`~slspy.synthesis.core.equations.equilibrate`).
        The default knows no units.
        """
        return None

    def objective_size(self, objective: Any, point: np.ndarray) -> float | None:
        """``|objective|`` at ``v = point`` (a cvxpy expression in :attr:`variable`), or ``None`` if it cannot be read.

        The objective cannot be read when it also depends on auxiliary variables
        (an epigraph, a certificate), whose values are unknown here.
        """
        if not hasattr(objective, "value") or self._balanced is None:
            return None
        if any(var is not self._balanced for var in objective.variables()):
            return None
        y = np.zeros(self._balanced.shape[0])
        y[: point.size] = point if self._scale is None else point / self._scale
        self._balanced.value = y
        try:
            value = objective.value
        finally:
            self._balanced.value = None
        return None if value is None else abs(float(value))

    def zero_quadratic(self):
        """The empty quadratic objective of this parametrization (the ``h`` of the first ``compose_quadratic``)."""
        from slspy.synthesis.core.quadratic import QuadraticForm

        return QuadraticForm()

    def __getitem__(self, name: str) -> FIRMapVariable:
        try:
            return self.maps[name]
        except KeyError:
            raise InvalidValueError(
                f"no closed-loop map {name!r} in this problem; it has {sorted(self.maps)}."
            ) from None

    def __contains__(self, name: str) -> bool:
        return name in self.maps

    def linear(self, terms: Iterable[tuple[str, Any, Any]], *, shift: int = 0) -> sp.csr_array:
        """Sum of ``L Phi_name R`` over ``terms = [(name, L, R), ...]`` as a sparse matrix on ``v``."""
        total = None
        for name, left, right in terms:
            m = self[name].transform(left, right, shift=shift)
            total = m if total is None else total + m
        if total is None:
            raise InvalidValueError("linear() needs at least one term.")
        return sp.csr_array(total)

    def expression(self, matrix: sp.csr_array, constant: np.ndarray | None = None) -> cp.Expression:
        """The cvxpy expression ``matrix @ v + constant``."""
        expr = matrix @ self.variable
        return expr if constant is None else expr + constant

    def add_constraints(self, constraints: Iterable[cp.Constraint]) -> None:
        """Register constraints on auxiliary variables that an objective introduces.

        An objective that needs an epigraph or a certificate (for example the
        Lyapunov matrix of :class:`~slspy.synthesis.sls.norms.HInf`) calls this
        from ``compose``; the algorithm adds :attr:`auxiliary_constraints` to
        the problem after every module has been composed.
        """
        self.auxiliary_constraints.extend(constraints)

    def coefficient(self, name: str, tau: int) -> cp.Expression:
        """``Phi_name[tau]`` as a cvxpy ``(rows, cols)`` expression (for user modules)."""
        import cvxpy as cp

        fmap = self[name]
        taps, rows, cols = fmap.shape
        if not 0 <= tau < taps:
            raise InvalidValueError(f"tau must be in 0..{taps - 1}; got {tau}.")
        sel = fmap.selector()[tau * rows * cols : (tau + 1) * rows * cols]
        return cp.reshape(sel @ self.variable, (rows, cols), order="C")

    # -- after the solve ---------------------------------------------------------
    @property
    def solved_vector(self) -> np.ndarray | None:
        """The decision vector ``v`` set by :meth:`set_value` (``None`` before a solve)."""
        return self._value

    def set_value(self, v: np.ndarray) -> None:
        self._value = np.asarray(v, dtype=float)

    def value(self, name: str) -> np.ndarray:
        """The solved ``Phi_name`` as an array ``(T+1, rows, cols)``."""
        if self._value is None:
            raise InvalidValueError("the problem has not been solved yet.")
        fmap = self[name]
        out = np.zeros(fmap.mask.size)
        out[fmap._flat] = self._value[fmap.offset : fmap.offset + fmap.size]
        return out.reshape(fmap.shape)
