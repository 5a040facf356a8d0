"""Linear time-invariant plants in the paper's partitioned form."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import (
    as_count,
    as_flag,
    as_matrix,
    as_positive_float,
    as_step_vector,
    as_vector,
    check_memory,
    readonly,
    to_dense,
)
from slspy.exceptions import DegenerateProblemWarning, DimensionError, InvalidValueError, NotSupportedError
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
    dt : float, optional
        Sampling time in seconds (``> 0``), kept by the python-control
        conversions (:meth:`to_control`, and a controller's ``to_control``).
        ``None`` (the default; ``True`` is accepted for it) means "discrete
        time, sampling time unspecified", python-control's ``dt=True``.

    See Also
    --------
    slspy.systems.LTIFIRSystem : the impulse-response form the IOP works with.
    slspy.systems.chain : generators of test plants.
    slspy.systems.SystemModel : the base class, for plants of your own.

    Notes
    -----
    The matrices are read-only attributes. Shapes and finiteness are checked
    here, once, and errors name the offending matrix. For the common case of a
    plant ``(A, B, C, D)`` with LQ weights and noise covariances, see
    :meth:`from_plant`; for python-control models, :meth:`from_control`.

    Examples
    --------
    >>> from slspy import LTISystem
    >>> plant = LTISystem(A=[[0.9]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0], [0.0]], D12=[[0.0], [1.0]])
    >>> plant.n_states, plant.n_regulated, plant.state_feedback
    (1, 2, True)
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
        dt: float | None = None,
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
        state_feedback = as_flag(state_feedback, "state_feedback")
        self._dt = _as_dt(dt)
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
    dt = property(lambda self: self._dt, doc="Sampling time in seconds, or ``None`` when unspecified.")

    @property
    def is_sparse(self) -> bool:
        """True when the matrices are stored as scipy.sparse arrays."""
        return sp.issparse(self._m["A"])

    def matrices(self) -> dict[str, Any]:
        """The nine matrices by name (the stored, read-only objects)."""
        return dict(self._m)

    def dense(self, name: str) -> np.ndarray:
        """Matrix ``name`` as a dense ndarray (a copy for sparse storage)."""
        if not isinstance(name, str) or name not in self._m:
            raise InvalidValueError(f"name must be one of {tuple(self._m)}; got {name!r}.")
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
        u, w = as_step_vector(u, "u", self.n_inputs), as_step_vector(w, "w", self.n_disturbances)
        if self.state_feedback:
            y = x.copy()
        else:
            y = m["C2"] @ x + m["D21"] @ w + m["D22"] @ u
        z = m["C1"] @ x + m["D11"] @ w + m["D12"] @ u
        return np.asarray(y, dtype=float), np.asarray(z, dtype=float)

    def step(self, u: np.ndarray, w: np.ndarray) -> None:
        m = self._m
        u, w = as_step_vector(u, "u", self.n_inputs), as_step_vector(w, "w", self.n_disturbances)
        self._x = np.asarray(m["A"] @ self._x + m["B1"] @ w + m["B2"] @ u, dtype=float)

    # -- conversions -------------------------------------------------------------
    def with_matrices(self, **changes: Any) -> LTISystem:
        """A copy with some matrices replaced (keywords as in the constructor)."""
        unknown = set(changes) - set(_NAMES) - {"x0", "state_feedback", "dt"}
        if unknown:
            raise InvalidValueError(f"unknown matrix name(s) {sorted(unknown)}; use {_NAMES}.")
        kwargs: dict[str, Any] = dict(self._m)
        kwargs["x0"] = self._x0
        kwargs["dt"] = self._dt
        kwargs["state_feedback"] = self.state_feedback
        if self.state_feedback:
            for k in ("C2", "D21", "D22"):
                kwargs.pop(k)
        kwargs.update(changes)
        return LTISystem(**kwargs)

    def to_control(self, *, max_bytes: float | None = None):
        """A python-control ``StateSpace`` with inputs ``[w; u]`` and outputs ``[z; y]``.

        The sampling time is :attr:`dt` (python-control's ``dt=True`` when it is
        ``None``). Partition it back with :meth:`from_control` using
        ``nmeas=n_outputs, ncon=n_inputs`` (python-control's ``h2syn`` convention).
        Needs python-control (``pip install 'slspy[control]'``).

        The signals are named as in :meth:`slspy.SimulationResult.to_control`:
        inputs ``w[0], ..., u[0], ...``, outputs ``z[0], ..., y[0], ...``, states
        ``x[0], ...``. A controller's ``to_control`` reads ``y[i]`` and drives
        ``u[i]``, so ``control.interconnect([P, K], inplist=[...w...],
        outlist=[...z...])`` connects them by name (``u = K y``, the sign slspy
        uses) when the loop has no algebraic part (``D22 = 0`` or a strictly
        proper controller; otherwise use ``P.lft(K)``).

        python-control stores dense matrices, so a sparse plant is densified:
        the memory that needs (the four blocks and their copies, about
        ``16 (n + n_z + n_y) (n + n_w + n_u)`` bytes) is estimated first and a
        plant that would not fit in ``max_bytes`` (default: the memory available
        now) raises :class:`~slspy.ResourceLimitError` before anything is
        allocated.

        Examples
        --------
        >>> from slspy.systems import chain
        >>> ss = chain(4).to_control()
        >>> ss.ninputs, ss.noutputs
        (8, 12)
        """
        control = _import_control()
        rows = self.n_states + self.n_regulated + self.n_outputs
        cols = self.n_states + self.n_disturbances + self.n_inputs
        check_memory(
            16.0 * rows * cols,
            f"a dense python-control StateSpace of this plant ({self.n_states} states, {cols - self.n_states} "
            f"inputs, {rows - self.n_states} outputs)",
            limit=max_bytes,
            advice="Simulate the plant with slspy.Simulator instead (it keeps sparse matrices sparse), or pass "
                   "max_bytes= if that memory really is there.",
        )
        d = self.dense
        b = np.hstack([d("B1"), d("B2")])
        c = np.vstack([d("C1"), d("C2")])
        dd = np.block([[d("D11"), d("D12")], [d("D21"), d("D22")]])
        return control.ss(
            d("A"), b, c, dd, dt=True if self._dt is None else self._dt,
            inputs=_labels(("w", self.n_disturbances), ("u", self.n_inputs)),
            outputs=_labels(("z", self.n_regulated), ("y", self.n_outputs)),
            states=_labels(("x", self.n_states)),
        )

    def to_statespace(self, *, max_bytes: float | None = None):
        """The same as :meth:`to_control` (the older name)."""
        return self.to_control(max_bytes=max_bytes)

    @classmethod
    def from_control(
        cls, plant: Any, *, nmeas: int, ncon: int, state_feedback: bool = False, x0: Any = None
    ) -> LTISystem:
        """Build from a discrete-time python-control ``StateSpace`` partitioned as in ``h2syn``.

        The last ``ncon`` inputs are the controls ``u`` (the rest are ``w``) and the
        last ``nmeas`` outputs are the measurements ``y`` (the rest are ``z``).
        The plant's sampling time becomes :attr:`dt` (``dt=True`` becomes ``None``).

        Parameters
        ----------
        plant : control.StateSpace
            Discrete time (``dt=True`` or ``dt > 0``).
        nmeas, ncon : int
            Number of measurements and of controls.
        state_feedback : bool, default False
            ``True`` declares ``y = x``: the measurement block must then be
            exactly that (``C2 = I``, ``D21 = 0``, ``D22 = 0``, ``nmeas = n_states``),
            or be absent (``nmeas = 0``). Any other measurement block is refused,
            never dropped.
        x0 : array_like, optional
            Initial state.

        Raises
        ------
        InvalidValueError
            Not a discrete-time ``StateSpace``, bad counts, or ``state_feedback=True``
            with a measurement block that is not ``y = x``.
        DimensionError
            ``nmeas``/``ncon`` larger than the plant's outputs/inputs.

        Warns
        -----
        DegenerateProblemWarning
            When the partition leaves no regulated output ``z`` (``nmeas`` equals
            the number of outputs) or no disturbance ``w`` (``ncon`` equals the
            number of inputs): every closed-loop norm from ``w`` to ``z`` is then 0,
            which usually means ``nmeas``/``ncon`` were swapped or too large.
        """
        return cls._partitioned(plant, nmeas=nmeas, ncon=ncon, state_feedback=state_feedback, x0=x0)

    @classmethod
    def _partitioned(
        cls, plant: Any, *, nmeas: int, ncon: int, state_feedback: bool, x0: Any, stacklevel: int = 3
    ) -> LTISystem:
        for name, value in (("nmeas", nmeas), ("ncon", ncon)):
            if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) and value < 0:
                raise InvalidValueError(f"{name} must be a non-negative integer; got {value!r}.")
        nmeas = as_count(nmeas, "nmeas (a non-negative integer)")
        ncon = as_count(ncon, "ncon (a non-negative integer)")
        state_feedback = as_flag(state_feedback, "state_feedback")
        try:
            a, b, c, d = (np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C), np.asarray(plant.D))
        except AttributeError:
            raise InvalidValueError(
                f"plant must be a python-control StateSpace (with A, B, C, D); got {type(plant).__name__}."
            ) from None
        dt = getattr(plant, "dt", True)
        if dt is None or dt is False or (not isinstance(dt, bool) and dt == 0):
            raise InvalidValueError(
                "plant must be a discrete-time StateSpace (dt=True or dt > 0); discretize it first, "
                "for example with control.sample_system(plant, Ts)."
            )
        n_in, n_out = b.shape[1], c.shape[0]
        if ncon > n_in or nmeas > n_out:
            raise DimensionError(
                f"the plant has {n_in} inputs and {n_out} outputs; ncon={ncon} and nmeas={nmeas} do not fit."
            )
        nw, nz = n_in - ncon, n_out - nmeas
        for missing, count, what in (("z", nz, f"nmeas={nmeas} takes all {n_out} outputs"),
                                     ("w", nw, f"ncon={ncon} takes all {n_in} inputs")):
            if count == 0:
                warnings.warn(
                    f"the partition leaves no {'regulated output z' if missing == 'z' else 'disturbance w'}: "
                    f"{what}, so every closed-loop map from w to z is zero and any controller is optimal. "
                    "Check nmeas and ncon (the last nmeas outputs are y, the last ncon inputs are u).",
                    DegenerateProblemWarning,
                    stacklevel=stacklevel,
                )
        kw: dict[str, Any] = dict(
            A=a, B1=b[:, :nw], B2=b[:, nw:], C1=c[:nz], D11=d[:nz, :nw], D12=d[:nz, nw:],
            x0=x0, dt=None if isinstance(dt, bool) else float(dt),
        )
        measurement = dict(C2=c[nz:], D21=d[nz:, :nw], D22=d[nz:, nw:])
        if not state_feedback:
            return cls(**kw, **measurement, state_feedback=False)
        n_x = a.shape[0]
        if nmeas == 0:
            return cls(**kw, state_feedback=True)
        if nmeas != n_x or not np.array_equal(measurement["C2"], np.eye(n_x)) or np.any(
            measurement["D21"]
        ) or np.any(measurement["D22"]):
            raise InvalidValueError(
                f"state_feedback=True declares y = x, but the plant's last nmeas={nmeas} outputs are not the "
                f"state (they need C2 = I of size {n_x}, D21 = 0 and D22 = 0). Pass state_feedback=False to keep "
                "this measurement, or nmeas=0 if the plant has no measurement outputs."
            )
        return cls(**kw, state_feedback=True)

    @classmethod
    def from_statespace(
        cls, plant: Any, *, nmeas: int, ncon: int, state_feedback: bool = False, x0: Any = None
    ) -> LTISystem:
        """The same as :meth:`from_control` (the older name)."""
        return cls._partitioned(plant, nmeas=nmeas, ncon=ncon, state_feedback=state_feedback, x0=x0)

    @classmethod
    def from_plant(
        cls,
        A: Any,
        B: Any,
        C: Any = None,
        D: Any = None,
        *,
        Q: Any = None,
        R: Any = None,
        W: Any = None,
        V: Any = None,
        x0: Any = None,
        dt: float | None = None,
    ) -> LTISystem:
        r"""The generalized plant of an LQ / LQG problem, from ``(A, B, C, D)``, weights and noise covariances.

        The physical plant and its cost are

        .. math::

            x[t+1] &= A x[t] + B u[t] + v_x[t], \qquad v_x \sim N(0, W) \\
            y[t] &= C x[t] + D u[t] + v_y[t], \qquad v_y \sim N(0, V) \\
            J &= \lim_{T \to \infty} \frac{1}{T}\, \mathbb{E} \sum_t x[t]' Q x[t] + u[t]' R u[t],

        with independent white noises. They become the partitioned plant with a
        unit-intensity disturbance ``w = [w_x; w_y]`` (``v_x = W^{1/2} w_x``,
        ``v_y = V^{1/2} w_y``) and ``z = [Q^{1/2} x; R^{1/2} u]``:

        .. math::

            B_1 = [W^{1/2}\ \ 0], \quad B_2 = B, \quad
            C_1 = \begin{bmatrix} Q^{1/2} \\ 0 \end{bmatrix}, \quad
            D_{12} = \begin{bmatrix} 0 \\ R^{1/2} \end{bmatrix}, \quad D_{11} = 0, \\
            C_2 = C, \quad D_{21} = [0\ \ V^{1/2}], \quad D_{22} = D,

        so that ``||T_zw||_2^2 = J`` for any stabilizing controller, and the H2
        optimum (``SLS + H2`` with a long horizon, :class:`~slspy.LQG`) is the
        LQG cost. ``M^{1/2}`` is the symmetric square root. With ``C`` omitted
        the plant is state feedback (``y = x``), ``w = w_x`` and ``V``, ``D``
        must be omitted too; the optimum is then the LQR cost ``trace(P W)``.

        Parameters
        ----------
        A : array_like, (n, n)
        B : array_like, (n, m)
        C : array_like, (p, n), optional
            Measurement matrix; ``None`` means state feedback.
        D : array_like, (p, m), optional
            Measurement feed-through (``D22``); zero by default.
        Q : array_like, (n, n), optional
            State weight, symmetric positive semidefinite; identity by default.
        R : array_like, (m, m), optional
            Input weight, symmetric positive definite; identity by default.
        W : array_like, (n, n), optional
            Process-noise covariance, symmetric positive semidefinite; identity by default.
        V : array_like, (p, p), optional
            Measurement-noise covariance, symmetric positive definite; identity by default.
        x0 : array_like, optional
        dt : float, optional
            Sampling time (see the class).

        Returns
        -------
        LTISystem
            ``n_regulated = n + m``; ``n_disturbances = n + p`` (``n`` for state feedback).

        Raises
        ------
        DimensionError
            A weight or covariance of the wrong size.
        InvalidValueError
            A weight that is not symmetric, or not (semi)definite as required.

        Examples
        --------
        >>> from slspy import LTISystem
        >>> plant = LTISystem.from_plant(A=[[1.1]], B=[[1.0]], C=[[1.0]], Q=[[2.0]], R=[[0.5]], W=[[0.1]], V=[[0.01]])
        >>> plant.n_regulated, plant.n_disturbances, plant.state_feedback
        (2, 2, False)
        """
        a = as_matrix(A, "A", allow_sparse=True)
        if a.shape[0] != a.shape[1]:
            raise DimensionError(f"A must be square; got shape {a.shape}.")
        n = a.shape[0]
        b = as_matrix(B, "B", shape=(n, None), allow_sparse=True)
        m = b.shape[1]
        state_feedback = C is None
        if state_feedback:
            for name, value in (("D", D), ("V", V)):
                if value is not None:
                    raise InvalidValueError(
                        f"{name} describes the measurement, but C is None (state feedback, y = x); "
                        f"give C for output feedback, or drop {name}."
                    )
            p = 0
        else:
            c = as_matrix(C, "C", shape=(None, n), allow_sparse=True)
            p = c.shape[0]
        q_half = _weight_root(Q, "Q", n, definite=False, what="the state weight")
        r_half = _weight_root(R, "R", m, definite=True, what="the input weight")
        w_half = _weight_root(W, "W", n, definite=False, what="the process-noise covariance")
        sparse = sp.issparse(a)

        def fmt(block: np.ndarray):
            return sp.csr_array(block) if sparse else block

        kw: dict[str, Any] = dict(
            A=a, B2=b, C1=fmt(np.vstack([q_half, np.zeros((m, n))])), D12=fmt(np.vstack([np.zeros((n, m)), r_half])),
            x0=x0, dt=dt,
        )
        if state_feedback:
            return cls(**kw, B1=fmt(w_half), state_feedback=True)
        v_half = _weight_root(V, "V", p, definite=True, what="the measurement-noise covariance")
        d22 = np.zeros((p, m)) if D is None else as_matrix(D, "D", shape=(p, m), allow_sparse=True)
        return cls(
            **kw, B1=fmt(np.hstack([w_half, np.zeros((n, p))])), C2=c,
            D21=fmt(np.hstack([np.zeros((p, n)), v_half])), D22=d22, state_feedback=False,
        )

    def __repr__(self) -> str:
        kind = "state feedback" if self.state_feedback else "output feedback"
        return (
            f"LTISystem(n_states={self.n_states}, n_inputs={self.n_inputs}, "
            f"n_disturbances={self.n_disturbances}, n_regulated={self.n_regulated}, "
            f"n_outputs={self.n_outputs}, {kind}{', sparse' if self.is_sparse else ''}"
            f"{'' if self._dt is None else f', dt={self._dt:g}'})"
        )


def _as_dt(dt: Any) -> float | None:
    """``None`` (or ``True``) for an unspecified sampling time, else a positive float."""
    if dt is None or dt is True:
        return None
    return as_positive_float(dt, "dt")


def _weight_root(value: Any, name: str, size: int, *, definite: bool, what: str) -> np.ndarray:
    """Symmetric square root of a symmetric positive (semi)definite ``size x size`` matrix (identity if None)."""
    if value is None:
        return np.eye(size)
    m = np.array(to_dense(as_matrix(value, name, shape=(size, size), allow_sparse=True)), dtype=float)
    scale = max(1.0, float(np.abs(m).max(initial=0.0)))
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-10 * scale):
        raise InvalidValueError(f"{name} ({what}) must be symmetric; got max |{name} - {name}'| = "
                                f"{float(np.abs(m - m.T).max()):.3g}.")
    vals, vecs = np.linalg.eigh((m + m.T) / 2)
    low = float(vals.min(initial=np.inf)) if size else np.inf
    tol = 1e-12 * scale * max(size, 1)
    if definite and size and low <= tol:
        raise InvalidValueError(
            f"{name} ({what}) must be positive definite; its smallest eigenvalue is {low:.3g}. "
            f"Add a small multiple of the identity to {name}."
        )
    if size and low < -1e-10 * scale:
        raise InvalidValueError(
            f"{name} ({what}) must be positive semidefinite; its smallest eigenvalue is {low:.3g}."
        )
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T


def _is_identity(matrix: Any, n: int) -> bool:
    """Whether ``matrix`` is the n x n identity, without densifying a sparse one."""
    if sp.issparse(matrix):
        return matrix.shape == (n, n) and (sp.csr_array(matrix) - sp.identity(n, format="csr")).count_nonzero() == 0
    return np.array_equal(matrix, np.eye(n))


def _nnz(matrix: Any) -> int:
    return int(matrix.count_nonzero()) if sp.issparse(matrix) else int(np.count_nonzero(matrix))


def _labels(*groups: tuple[str, int]) -> list[str]:
    """python-control signal names ``name[i]`` for each ``(name, count)``, in order."""
    return [f"{name}[{i}]" for name, count in groups for i in range(count)]


def _import_control():
    try:
        import control
    except ImportError:  # pragma: no cover - depends on the environment
        raise NotSupportedError(
            "python-control is needed for StateSpace conversions: pip install 'slspy[control]'."
        ) from None
    return control
