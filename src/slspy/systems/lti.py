"""Linear time-invariant plants in the paper's partitioned form."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_matrix, as_vector, readonly, to_dense
from slspy.exceptions import DimensionError, InvalidValueError, NotSupportedError
from slspy.systems.base import SystemModel

__all__ = ["LTISystem"]

_NAMES = ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21", "D22")


def _dim(name: str, axis: int, given: dict[str, Any], owners: tuple[tuple[str, int], ...]):
    """First dimension among ``owners`` that is given; None if none is."""
    for owner, ax in owners:
        if given.get(owner) is not None:
            return given[owner].shape[ax]
    return None


class LTISystem(SystemModel):
    r"""A discrete-time LTI plant.

    .. math::

        x[t+1] &= A x[t] + B_1 w[t] + B_2 u[t] \\
        z[t]   &= C_1 x[t] + D_{11} w[t] + D_{12} u[t] \\
        y[t]   &= C_2 x[t] + D_{21} w[t] + D_{22} u[t]

    Parameters
    ----------
    A, B1, B2, C1, D11, D12, C2, D21, D22 : array_like or scipy.sparse, optional
        The matrices. Only ``A`` is required; a missing matrix is zero of the
        size that the others imply (a dimension that no matrix implies is 0).
        Sparse input stays sparse (CSR); missing blocks are then sparse zeros.
    state_feedback : bool, optional
        ``True`` means the controller measures the state: ``y = x`` (``C2 = I``,
        ``D21 = 0``, ``D22 = 0``). The default (``None``) is ``True`` exactly when
        none of ``C2, D21, D22`` is given.
    x0 : array_like, optional
        Initial state (zero by default).

    Notes
    -----
    The matrices are read-only attributes. Shapes and finiteness are checked
    here, once, and errors name the offending matrix.
    """

    def __init__(
        self,
        *,
        A: Any,
        B1: Any = None,
        B2: Any = None,
        C1: Any = None,
        D11: Any = None,
        D12: Any = None,
        C2: Any = None,
        D21: Any = None,
        D22: Any = None,
        state_feedback: bool | None = None,
        x0: Any = None,
    ) -> None:
        if A is None:
            raise InvalidValueError("A is required: LTISystem(A=..., ...) needs the state matrix.")
        raw = dict(A=A, B1=B1, B2=B2, C1=C1, D11=D11, D12=D12, C2=C2, D21=D21, D22=D22)
        given = {k: (None if v is None else as_matrix(v, k, allow_sparse=True)) for k, v in raw.items()}
        a = given["A"]
        if a.shape[0] != a.shape[1]:
            raise DimensionError(f"A must be square; got shape {a.shape}.")
        n_x = a.shape[0]
        if n_x == 0:
            raise DimensionError("A must have at least one state; got a 0x0 matrix.")
        if state_feedback is None:
            state_feedback = all(given[k] is None for k in ("C2", "D21", "D22"))
        if not isinstance(state_feedback, (bool, np.bool_)):
            raise InvalidValueError(f"state_feedback must be True or False; got {state_feedback!r}.")
        n_u = _dim("u", 1, given, (("B2", 1), ("D12", 1), ("D22", 1)))
        n_w = _dim("w", 1, given, (("B1", 1), ("D11", 1), ("D21", 1)))
        n_z = _dim("z", 0, given, (("C1", 0), ("D11", 0), ("D12", 0)))
        n_y = _dim("y", 0, given, (("C2", 0), ("D21", 0), ("D22", 0)))
        n_u, n_w, n_z = (0 if d is None else d for d in (n_u, n_w, n_z))
        if state_feedback:
            if n_y is not None and n_y != n_x:
                raise DimensionError(
                    f"state_feedback=True means y = x with {n_x} entries, but C2/D21/D22 "
                    f"imply {n_y} measurements; drop them or set state_feedback=False."
                )
            n_y = n_x
        elif n_y is None:
            n_y = 0
        shapes = dict(
            A=(n_x, n_x), B1=(n_x, n_w), B2=(n_x, n_u),
            C1=(n_z, n_x), D11=(n_z, n_w), D12=(n_z, n_u),
            C2=(n_y, n_x), D21=(n_y, n_w), D22=(n_y, n_u),
        )
        sparse = sp.issparse(a)
        mats: dict[str, Any] = {}
        for name in _NAMES:
            m = given[name]
            if m is None:
                if state_feedback and name == "C2":
                    m = sp.identity(n_x, format="csr") if sparse else readonly(np.eye(n_x))
                else:
                    m = sp.csr_array(shapes[name]) if sparse else readonly(np.zeros(shapes[name]))
            elif m.shape != shapes[name]:
                raise DimensionError(
                    f"{name} must have shape {shapes[name]} (from the other matrices: "
                    f"{n_x} states, {n_w} disturbances, {n_u} inputs, {n_z} regulated "
                    f"outputs, {n_y} measurements); got {m.shape}."
                )
            mats[name] = sp.csr_array(m) if sp.issparse(m) else m
        if state_feedback:
            ident_ok = _is_identity(mats["C2"], n_x)
            if not ident_ok or _nnz(mats["D21"]) or _nnz(mats["D22"]):
                raise InvalidValueError(
                    "state_feedback=True means y = x: C2 must be the identity and D21, D22 "
                    "zero; drop them or set state_feedback=False."
                )
        self._m = mats
        self.n_states = n_x
        self.n_inputs = n_u
        self.n_disturbances = n_w
        self.n_regulated = n_z
        self.n_outputs = n_y
        self.state_feedback = bool(state_feedback)
        self._x0 = readonly(np.zeros(n_x) if x0 is None else as_vector(x0, "x0", size=n_x).copy())
        self._x = self._x0.copy()

    # -- read-only matrices ------------------------------------------------------
    A = property(lambda self: self._m["A"], doc="State matrix (n_states, n_states).")
    B1 = property(lambda self: self._m["B1"], doc="Disturbance input (n_states, n_disturbances).")
    B2 = property(lambda self: self._m["B2"], doc="Control input (n_states, n_inputs).")
    C1 = property(lambda self: self._m["C1"], doc="Regulated output (n_regulated, n_states).")
    D11 = property(lambda self: self._m["D11"], doc="w -> z feed-through.")
    D12 = property(lambda self: self._m["D12"], doc="u -> z feed-through.")
    C2 = property(lambda self: self._m["C2"], doc="Measurement (n_outputs, n_states).")
    D21 = property(lambda self: self._m["D21"], doc="w -> y feed-through.")
    D22 = property(lambda self: self._m["D22"], doc="u -> y feed-through.")
    x0 = property(lambda self: self._x0, doc="Initial state (read-only).")

    @property
    def is_sparse(self) -> bool:
        """True when the matrices are stored as scipy.sparse arrays."""
        return sp.issparse(self._m["A"])

    def matrices(self) -> dict[str, Any]:
        """The nine matrices by name (the stored, read-only objects)."""
        return dict(self._m)

    def dense(self, name: str) -> np.ndarray:
        """Matrix ``name`` as a dense ndarray (a copy for sparse storage)."""
        return to_dense(self._m[name])

    # -- SystemModel ---------------------------------------------------------
    def reset(self) -> None:
        self._x = self._x0.copy()

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    @property
    def input_feedthrough(self) -> np.ndarray:
        return self.dense("D22") if not self.is_sparse else self._m["D22"]

    def outputs(self, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, x = self._m, self._x
        if self.state_feedback:
            y = x.copy()
        else:
            y = m["C2"] @ x + m["D21"] @ w + m["D22"] @ u
        z = m["C1"] @ x + m["D11"] @ w + m["D12"] @ u
        return np.asarray(y, dtype=float), np.asarray(z, dtype=float)

    def step(self, u: np.ndarray, w: np.ndarray) -> None:
        m = self._m
        self._x = np.asarray(m["A"] @ self._x + m["B1"] @ w + m["B2"] @ u, dtype=float)

    # -- conversions -------------------------------------------------------------
    def with_matrices(self, **changes: Any) -> LTISystem:
        """A copy with some matrices replaced (keywords as in the constructor)."""
        unknown = set(changes) - set(_NAMES) - {"x0", "state_feedback"}
        if unknown:
            raise InvalidValueError(f"unknown matrix name(s) {sorted(unknown)}; use {_NAMES}.")
        kwargs: dict[str, Any] = dict(self._m)
        kwargs["x0"] = self._x0
        kwargs["state_feedback"] = self.state_feedback
        if self.state_feedback:
            for k in ("C2", "D21", "D22"):
                kwargs.pop(k)
        kwargs.update(changes)
        return LTISystem(**kwargs)

    def to_statespace(self):
        """A python-control ``StateSpace`` (dt=True) with inputs ``[w; u]`` and outputs ``[z; y]``.

        Partition it back with :meth:`from_statespace` using
        ``nmeas=n_outputs, ncon=n_inputs`` (python-control's ``h2syn`` convention).
        """
        control = _import_control()
        d = self.dense
        b = np.hstack([d("B1"), d("B2")])
        c = np.vstack([d("C1"), d("C2")])
        dd = np.block([[d("D11"), d("D12")], [d("D21"), d("D22")]])
        return control.ss(d("A"), b, c, dd, dt=True)

    @classmethod
    def from_statespace(cls, plant: Any, *, nmeas: int, ncon: int, state_feedback: bool = False) -> LTISystem:
        """Build from a python-control ``StateSpace`` partitioned as in ``h2syn``.

        The last ``ncon`` inputs are the controls ``u`` (the rest are ``w``) and the
        last ``nmeas`` outputs are the measurements ``y`` (the rest are ``z``).
        """
        for name, value in (("nmeas", nmeas), ("ncon", ncon)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise InvalidValueError(f"{name} must be a non-negative integer; got {value!r}.")
        try:
            a, b, c, d = (np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C), np.asarray(plant.D))
        except AttributeError:
            raise InvalidValueError(
                f"plant must be a python-control StateSpace (with A, B, C, D); got {type(plant).__name__}."
            ) from None
        dt = getattr(plant, "dt", True)
        if dt in (0, None) or dt is False:
            raise InvalidValueError("plant must be a discrete-time StateSpace (dt=True or dt > 0).")
        n_in, n_out = b.shape[1], c.shape[0]
        if ncon > n_in or nmeas > n_out:
            raise DimensionError(
                f"the plant has {n_in} inputs and {n_out} outputs; ncon={ncon} and nmeas={nmeas} do not fit."
            )
        nw, nz = n_in - ncon, n_out - nmeas
        kw: dict[str, Any] = dict(
            A=a, B1=b[:, :nw], B2=b[:, nw:], C1=c[:nz], D11=d[:nz, :nw], D12=d[:nz, nw:]
        )
        if state_feedback:
            return cls(**kw, state_feedback=True)
        return cls(**kw, C2=c[nz:], D21=d[nz:, :nw], D22=d[nz:, nw:], state_feedback=False)

    def __repr__(self) -> str:
        kind = "state feedback" if self.state_feedback else "output feedback"
        return (
            f"LTISystem(n_states={self.n_states}, n_inputs={self.n_inputs}, "
            f"n_disturbances={self.n_disturbances}, n_regulated={self.n_regulated}, "
            f"n_outputs={self.n_outputs}, {kind}{', sparse' if self.is_sparse else ''})"
        )


def _is_identity(matrix: Any, n: int) -> bool:
    """Whether ``matrix`` is the n x n identity, without densifying a sparse one."""
    if sp.issparse(matrix):
        return matrix.shape == (n, n) and (sp.csr_array(matrix) - sp.identity(n, format="csr")).count_nonzero() == 0
    return np.array_equal(matrix, np.eye(n))


def _nnz(matrix: Any) -> int:
    return int(matrix.count_nonzero()) if sp.issparse(matrix) else int(np.count_nonzero(matrix))


def _import_control():
    try:
        import control
    except ImportError:  # pragma: no cover - depends on the environment
        raise NotSupportedError(
            "python-control is needed for StateSpace conversions: pip install 'slspy[control]'."
        ) from None
    return control
