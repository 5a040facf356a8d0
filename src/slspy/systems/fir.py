"""Plants given by their impulse responses (finite impulse response, FIR)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from slspy._lazy import lazy_module
from slspy._validation import as_count, as_real, as_real_array, as_step_vector, check_memory, readonly
from slspy.exceptions import DimensionError, InvalidValueError, TruncationWarning
from slspy.fir import impulse_coefficients, stack_taps
from slspy.systems.base import SystemModel
from slspy.systems.lti import LTISystem, _as_dt

la = lazy_module("scipy.linalg")

__all__ = ["LTIFIRSystem"]


def _coefficients(value: Any, name: str, shape: tuple[int | None, int | None]) -> np.ndarray:
    a = as_real_array(value, name, what="numeric coefficients (taps, rows, cols)")
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[0] < 1:
        raise DimensionError(f"{name} must have shape (taps, rows, cols) with taps >= 1; got {a.shape}.")
    for axis, want in zip((1, 2), shape):
        if want is not None and a.shape[axis] != want:
            raise DimensionError(
                f"{name} must have {want} {'rows' if axis == 1 else 'columns'} (from the other maps); got {a.shape}."
            )
    if not np.all(np.isfinite(a)):
        raise InvalidValueError(f"{name} has NaN or infinite entries.")
    return readonly(a)


class LTIFIRSystem(SystemModel):
    r"""An LTI plant given by the impulse-response coefficients of its four maps.

    .. math::

        y[t] &= \sum_{k=0}^{L-1} G[k]\, u[t-k] + \sum_{k=0}^{L-1} P_{yw}[k]\, w[t-k] \\
        z[t] &= \sum_{k=0}^{L-1} P_{zu}[k]\, u[t-k] + \sum_{k=0}^{L-1} P_{zw}[k]\, w[t-k]

    with ``G = P_yu`` and inputs before ``t = 0`` equal to zero. This is the
    form the Input-Output Parametrization (:class:`~slspy.IOP`) works with.

    Parameters
    ----------
    G, P_yw, P_zu, P_zw : array_like, shape ``(taps, rows, cols)``
        Coefficient ``k`` multiplies ``z^-k``. ``G`` is required (``(taps, n_outputs, n_inputs)``);
        a missing map is zero. The maps may have different numbers of taps.
    source_spectral_radius : float, optional
        Spectral radius of the state-space plant this FIR model approximates
        (set by :meth:`from_lti`; ``None`` when unknown). :class:`~slspy.IOP`
        warns when it is ``>= 1``.
    dt : float, optional
        Sampling time in seconds (``None``, the default, or ``True``: unspecified),
        as :attr:`slspy.LTISystem.dt`. :meth:`from_lti` keeps the plant's,
        :meth:`to_lti` hands it on, and a controller designed for this model
        remembers it (``sampling_time``), so python-control conversions keep it.

    See Also
    --------
    slspy.systems.LTISystem : the state-space form (:meth:`from_lti` truncates it).
    slspy.iop.IOP : the synthesis that uses this form.

    Notes
    -----
    The time-domain state is the history of past inputs,
    ``[u[t-1]; ...; u[t-L+1]; w[t-1]; ...; w[t-L+1]]`` (newest first); :meth:`reset`
    clears it, so every simulation starts from rest. This history is what a
    :class:`~slspy.SimulationResult` records as ``x`` for an FIR plant (an FIR
    model has no physical state); ``y`` and ``z`` are the plant's signals. ``input_feedthrough`` is ``G[0]``.

    Examples
    --------
    The taps of a state-space plant are its Markov parameters ``G[k] = C2 A^(k-1) B2``:

    >>> import numpy as np
    >>> import slspy
    >>> plant = slspy.systems.chain(3)
    >>> fir = slspy.LTIFIRSystem.from_lti(plant, taps=30)
    >>> fir.G.shape, bool(np.allclose(fir.G[2], plant.C2 @ plant.A @ plant.B2))
    ((30, 3, 3), True)
    """

    state_feedback = False

    def __init__(
        self,
        *,
        G: Any,
        P_yw: Any = None,
        P_zu: Any = None,
        P_zw: Any = None,
        n_disturbances: int | None = None,
        n_regulated: int | None = None,
        source_spectral_radius: float | None = None,
        dt: float | None = None,
    ) -> None:
        self._dt = _as_dt(dt)
        g = _coefficients(G, "G", (None, None))
        p, m = g.shape[1:]
        # every given map is checked before its shape is read (a string or a ragged list has none)
        P_yw, P_zu, P_zw = (None if v is None else _coefficients(v, name, (None, None))
                            for v, name in ((P_yw, "P_yw"), (P_zu, "P_zu"), (P_zw, "P_zw")))
        n_w = n_disturbances
        if n_w is None:
            n_w = np.shape(P_yw)[-1] if P_yw is not None else (np.shape(P_zw)[-1] if P_zw is not None else 0)
        n_z = n_regulated
        if n_z is None:
            n_z = np.shape(P_zu)[-2] if P_zu is not None else (np.shape(P_zw)[-2] if P_zw is not None else 0)
        n_w, n_z = as_count(n_w, "n_disturbances"), as_count(n_z, "n_regulated")
        check_memory(8.0 * (p * n_w + n_z * m + n_z * n_w), f"an LTIFIRSystem with {n_w} disturbances and {n_z} "
                     "regulated outputs", advice="Give n_disturbances and n_regulated that fit the maps.")
        self.G = g
        self.P_yw = _coefficients(np.zeros((1, p, n_w)) if P_yw is None else P_yw, "P_yw", (p, n_w))
        self.P_zu = _coefficients(np.zeros((1, n_z, m)) if P_zu is None else P_zu, "P_zu", (n_z, m))
        self.P_zw = _coefficients(np.zeros((1, n_z, n_w)) if P_zw is None else P_zw, "P_zw", (n_z, n_w))
        self.n_inputs, self.n_outputs, self.n_disturbances, self.n_regulated = m, p, n_w, n_z
        self.taps = max(a.shape[0] for a in (self.G, self.P_yw, self.P_zu, self.P_zw))
        self.source_spectral_radius = (None if source_spectral_radius is None
                                       else as_real(source_spectral_radius, "source_spectral_radius", minimum=0.0))
        self.n_states = (self.taps - 1) * (m + n_w)
        # Padded coefficient blocks [M[0], M[1], ..., M[L-1]] side by side.
        L = self.taps
        self._gy = stack_taps(self.G, 0, L), stack_taps(self.P_yw, 0, L)
        self._gz = stack_taps(self.P_zu, 0, L), stack_taps(self.P_zw, 0, L)
        self.reset()

    # -- construction from a state-space plant ---------------------------------------
    @classmethod
    def from_lti(cls, system: LTISystem, *, taps: int, tol: float = 1e-8) -> LTIFIRSystem:
        r"""Truncate ``system`` to its first ``taps`` impulse-response coefficients.

        ``G[0] = D22``, ``G[k] = C2 A^{k-1} B2`` and likewise
        ``P_yw = (C2, B1, D21)``, ``P_zu = (C1, B2, D12)``, ``P_zw = (C1, B1, D11)``,
        for ``k = 1..taps-1``.

        Warns
        -----
        TruncationWarning
            When the cut-off tail is not negligible: its energy
            ``sum_{k >= taps} ||[C1; C2] A^{k-1} [B1 B2]||_F^2`` relative to the
            whole impulse response exceeds ``tol**2`` (or is infinite, for an
            unstable or marginally stable ``A``). The message gives its size.
        """
        if not isinstance(system, LTISystem):
            raise InvalidValueError(f"from_lti needs an LTISystem; got {type(system).__name__}.")
        taps = as_count(taps, "taps", minimum=1)
        tol = as_real(tol, "tol", minimum=0.0)
        rows, cols = system.n_regulated + system.n_outputs, system.n_disturbances + system.n_inputs
        check_memory(3 * 8.0 * taps * rows * cols, f"{taps} impulse-response coefficients of {rows}x{cols}",
                     advice="Use fewer taps.")
        d = system.dense
        A, B1, B2, C1, C2 = d("A"), d("B1"), d("B2"), d("C1"), d("C2")
        n_w = B1.shape[1]
        B = np.hstack([B1, B2])
        C = np.vstack([C1, C2])
        D = np.block([[d("D11"), d("D12")], [d("D21"), d("D22")]])
        nz = C1.shape[0]
        with np.errstate(over="ignore", invalid="ignore"):  # an unstable plant may overflow: refused below
            coef = impulse_coefficients(A, B, C, D, taps)
            # The cut-off tail starts at coefficient `taps` = C A^{taps-1} B; its energy needs A^{taps-1} B itself.
            ab = np.linalg.matrix_power(A, taps - 1) @ B
            head = float(np.sum(coef**2))
        rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0
        if not (np.all(np.isfinite(coef)) and np.isfinite(head) and np.all(np.isfinite(ab))):
            bad = int(np.argmax(~np.isfinite(coef).reshape(coef.shape[0], -1).all(axis=1))) if not np.all(
                np.isfinite(coef)) else taps
            raise InvalidValueError(
                f"the impulse response of this plant (spectral radius {rho:.6g}) overflows floating point by "
                f"coefficient {bad}: truncating it to {taps} taps is meaningless. Use fewer taps or stabilize the "
                "plant first."
            )
        if rho < 1.0 - 1e-9:
            Wo = la.solve_discrete_lyapunov(A.T, C.T @ C)
            tail = max(float(np.trace(ab.T @ Wo @ ab)), 0.0)
        else:
            tail = np.inf
        total = head + tail
        rel = np.sqrt(tail / total) if total > 0 and np.isfinite(tail) else (np.inf if tail else 0.0)
        if rel > tol:
            first = float(np.linalg.norm(C @ ab))
            if np.isfinite(tail):
                size = f"the cut-off tail has energy {tail:.3g} ({rel:.3g} of the impulse response in 2-norm)"
            else:
                size = (
                    f"the impulse response does not decay (spectral radius {rho:.6g} >= 1), so the cut-off tail is "
                    "infinite"
                )
            warnings.warn(
                f"truncating the plant to {taps} taps: {size}; the first dropped coefficient has norm {first:.3g}. "
                "Use more taps, or a plant whose impulse response has decayed.",
                TruncationWarning,
                stacklevel=2,
            )
        return cls(
            G=coef[:, nz:, n_w:],
            P_yw=coef[:, nz:, :n_w],
            P_zu=coef[:, :nz, n_w:],
            P_zw=coef[:, :nz, :n_w],
            n_disturbances=n_w,
            n_regulated=nz,
            source_spectral_radius=rho,
            dt=system.dt,
        )

    def to_lti(self) -> LTISystem:
        """The shift-register state-space realization (state as in the class notes).

        The state ``[u[t-1]; ...; u[t-L+1]; w[t-1]; ...; w[t-L+1]]`` of the
        returned :class:`~slspy.LTISystem` equals :attr:`state` under the same inputs.
        """
        L, m, n_w = self.taps, self.n_inputs, self.n_disturbances
        ku, kw = (L - 1) * m, (L - 1) * n_w
        n = ku + kw
        A = np.zeros((n, n))
        B1 = np.zeros((n, n_w))
        B2 = np.zeros((n, m))
        if L > 1:
            A[m:ku, : ku - m] = np.eye(ku - m)
            A[ku + n_w :, ku : n - n_w] = np.eye(kw - n_w)
            B2[:m] = np.eye(m)
            B1[ku : ku + n_w] = np.eye(n_w)
        (gu, gw), (zu, zw) = self._gy, self._gz
        C2 = np.hstack([gu[:, m:], gw[:, n_w:]])
        C1 = np.hstack([zu[:, m:], zw[:, n_w:]])
        if n == 0:
            A = np.zeros((1, 1))
            B1, B2 = np.zeros((1, n_w)), np.zeros((1, m))
            C1, C2 = np.zeros((self.n_regulated, 1)), np.zeros((self.n_outputs, 1))
        return LTISystem(
            A=A, B1=B1, B2=B2, C1=C1, D11=self.P_zw[0], D12=self.P_zu[0],
            C2=C2, D21=self.P_yw[0], D22=self.G[0], state_feedback=False, dt=self._dt,
        )

    dt = property(lambda self: self._dt, doc="Sampling time in seconds, or ``None`` when unspecified.")

    # -- SystemModel -------------------------------------------------------------------
    def reset(self) -> None:
        L = self.taps
        self._u = np.zeros((L - 1) * self.n_inputs)
        self._w = np.zeros((L - 1) * self.n_disturbances)

    @property
    def state(self) -> np.ndarray:
        return np.concatenate([self._u, self._w])

    @property
    def input_feedthrough(self) -> np.ndarray:
        return np.array(self.G[0])

    def outputs(self, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u, w = as_step_vector(u, "u", self.n_inputs), as_step_vector(w, "w", self.n_disturbances)
        uh = np.concatenate([u, self._u])
        wh = np.concatenate([w, self._w])
        (gu, gw), (zu, zw) = self._gy, self._gz
        return gu @ uh + gw @ wh, zu @ uh + zw @ wh

    def step(self, u: np.ndarray, w: np.ndarray) -> None:
        m, n_w = self.n_inputs, self.n_disturbances
        u, w = as_step_vector(u, "u", m), as_step_vector(w, "w", n_w)
        if self._u.size:
            self._u = np.concatenate([u, self._u[:-m]]) if m else self._u
        if self._w.size:
            self._w = np.concatenate([w, self._w[:-n_w]]) if n_w else self._w

    def __repr__(self) -> str:
        return (
            f"LTIFIRSystem(taps={self.taps}, n_inputs={self.n_inputs}, n_disturbances={self.n_disturbances}, "
            f"n_regulated={self.n_regulated}, n_outputs={self.n_outputs})"
        )
