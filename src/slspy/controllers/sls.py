"""Time-domain realizations of SLS closed-loop maps."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._io.registry import register_controller
from slspy._validation import as_flag, as_matrix, as_step_vector, readonly
from slspy.controllers._innovation import InnovationRecursion
from slspy.controllers.base import ControllerModel, _check_realization_memory
from slspy.controllers.linear import (
    StateSpaceController,
    _check_order_arguments,
    export_statespace,
    recursion_statespace,
)
from slspy.exceptions import DimensionError, InvalidValueError
from slspy.fir import SparseFIRMap, as_fir, stack_taps

# SparseFIRMap lives in slspy.fir; it is re-exported here, where the results' maps first used it.
__all__ = ["SLSStateFeedbackController", "SLSOutputFeedbackController", "SparseFIRMap"]


def _is_sparse_fir(value: Any) -> bool:
    if isinstance(value, SparseFIRMap):
        return True
    return isinstance(value, (list, tuple)) and len(value) > 0 and all(sp.issparse(t) for t in value)


def _fir(array: Any, name: str) -> np.ndarray:
    return as_fir(array, name, min_taps=2)


class SLSStateFeedbackController(ControllerModel):
    r"""The state-feedback SLS controller ``u = Phi_u Phi_x^{-1} x`` in the time domain.

    With FIR maps of horizon ``T`` (``phi_x[1] = I``):

    .. math::

        \hat\delta[t] &= x[t] - \sum_{\tau=2}^{T} \Phi_x[\tau]\, \hat\delta[t+1-\tau], \\
        u[t] &= \sum_{\tau=1}^{T} \Phi_u[\tau]\, \hat\delta[t+1-\tau],

    where ``delta-hat`` is the controller's estimate of the disturbance that
    entered the state (``delta-hat[t] = B1 w[t-1]``, and ``x[0]`` at ``t = 0``).
    Past estimates start at zero. ``sparse=True`` stores the maps sparsely
    (localized designs), so a step costs time proportional to their non-zeros.

    Attributes ``phi_x`` (T+1, n, n) and ``phi_u`` (T+1, m, n) are read-only;
    ``sparse`` says whether the maps are stored sparsely. The recursion is the
    one of :class:`~slspy.controllers.iop.IOPController` with ``M_0 = I``,
    ``F[k] = Phi_x[k+1]`` and ``G[k] = Phi_u[k+1]``.

    Sparse storage: pass ``phi_x``/``phi_u`` as :class:`SparseFIRMap` or as
    lists of ``scipy.sparse`` matrices (one per ``tau``); the controller then
    never forms a dense array (``sparse`` is implied), and ``phi_x``/``phi_u``
    are those :class:`SparseFIRMap` objects (``.toarray()`` for dense).
    The taps ``[Phi[2], ..., Phi[T]]`` are stacked side by side for the
    recursion on first use (``reset``, ``output``, a realization), not when
    the controller is made: a synthesis whose result is only inspected or
    saved never copies its maps.
    """

    _readonly_attributes = ("phi_x", "phi_u")

    def __init__(self, *, phi_x: Any, phi_u: Any, sparse: bool = False) -> None:
        sparse = as_flag(sparse, "sparse")
        if _is_sparse_fir(phi_x) or _is_sparse_fir(phi_u):
            self.phi_x = phi_x if isinstance(phi_x, SparseFIRMap) else SparseFIRMap(phi_x)
            self.phi_u = phi_u if isinstance(phi_u, SparseFIRMap) else SparseFIRMap(phi_u)
            self.sparse = True
        else:
            self.phi_x = _fir(phi_x, "phi_x")
            self.phi_u = _fir(phi_u, "phi_u")
            self.sparse = sparse
        self._set_dimensions()

    @property
    def _recursion(self) -> InnovationRecursion:
        """The recursion on the stacked taps, built on first use (by a simulation, say), not by the synthesis.

        Stacking copies every tap once more (for a localized design of ``10^6`` states, gigabytes), which a
        result that is only inspected or saved never needs.
        """
        recursion = self.__dict__.get("_built_recursion")
        if recursion is None:
            if self.sparse:
                u1 = self.phi_u.taps[1] if isinstance(self.phi_u, SparseFIRMap) else sp.csr_array(self.phi_u[1])
            else:
                u1 = self.phi_u[1]
            recursion = InnovationRecursion(
                feedback=stack_taps(self.phi_x, 2, sparse=self.sparse),
                output_now=u1,
                output_past=stack_taps(self.phi_u, 2, sparse=self.sparse),
            )
            self.__dict__["_built_recursion"] = recursion
        return recursion

    def _set_dimensions(self) -> None:
        """Check that the maps fit together and set the declared dimensions."""
        taps, n, n2 = self.phi_x.shape
        if n != n2 or self.phi_u.shape[0] != taps or self.phi_u.shape[2] != n:
            raise DimensionError(
                f"phi_x must be (T+1, n, n) and phi_u (T+1, m, n) with the same T+1; got "
                f"{self.phi_x.shape} and {self.phi_u.shape}."
            )
        self.horizon = taps - 1
        self.n_measurements = n
        self.n_controls = self.phi_u.shape[1]

    def _init_arguments(self) -> dict[str, Any]:
        return {"phi_x": self.phi_x, "phi_u": self.phi_u, "sparse": self.sparse}

    def reset(self) -> None:
        # Past estimates delta[t-1], ..., delta[t-T+1] start at zero.
        self._recursion.reset()

    def output(self, y: np.ndarray) -> np.ndarray:
        return self._recursion.output(as_step_vector(y, "y", self.n_measurements))

    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        self._recursion.update(as_step_vector(y, "y", self.n_measurements))

    @property
    def feedthrough(self) -> np.ndarray:
        return self._recursion.feedthrough

    def to_statespace(
        self, *, max_bytes: float | None = None, order: int | None = None, tol: float | None = None
    ) -> StateSpaceController:
        """The realization with state ``[delta[t-1]; ...; delta[t-T+1]]`` (dense, ``(T-1) n`` states).

        Its poles are the zeros of ``det(z Phi_x(z))`` (see
        :meth:`ControllerModel.to_statespace`). ``order`` / ``tol`` return its
        balanced truncation instead. For a python-control ``StateSpace`` use
        :meth:`to_control`. The memory the dense realization (and a reduction)
        needs is estimated first; when it exceeds ``max_bytes`` (default: the
        memory available now), :class:`~slspy.ResourceLimitError` says how much
        is needed and what fits.
        """
        return recursion_statespace(self, self._recursion, max_bytes=max_bytes, order=order, tol=tol)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n={self.n_measurements}, m={self.n_controls}, T={self.horizon}, "
            f"sparse={self.sparse})"
        )


class SLSOutputFeedbackController(ControllerModel):
    r"""The output-feedback SLS controller ``K = Phi_uy - Phi_ux Phi_xx^{-1} Phi_xy`` in the time domain.

    The paper's equation (with ``T`` the FIR horizon and ``phi_xx[1] = I``):

    .. math::

        \bar y[t] &= y[t] - D_{22} u[t] \\
        u'[t] &= \sum_{\tau=1}^{T} \Phi_{ux}[\tau]\, \beta[t+1-\tau]
                 + \sum_{\tau=1}^{T} \Phi_{uy}[\tau]\, \bar y[t-\tau] \\
        u[t] &= (I + \Phi_{uy}[0] D_{22})^{-1} \left(u'[t] + \Phi_{uy}[0]\, y[t]\right) \\
        \beta[t+1] &= -\sum_{\tau=2}^{T} \Phi_{xx}[\tau]\, \beta[t+2-\tau]
                     - \sum_{\tau=1}^{T} \Phi_{xy}[\tau]\, \bar y[t+1-\tau]

    with ``beta[0] = 0`` and zero past. This realizes the block diagram with
    ``z(I - z Phi_xx)``, ``z Phi_ux`` and ``-z Phi_xy``.
    """

    _readonly_attributes = ("phi_xx", "phi_ux", "phi_xy", "phi_uy", "D22")

    def __init__(self, *, phi_xx: Any, phi_ux: Any, phi_xy: Any, phi_uy: Any, D22: Any = None) -> None:
        given = {"phi_xx": phi_xx, "phi_ux": phi_ux, "phi_xy": phi_xy, "phi_uy": phi_uy}
        self.sparse = any(isinstance(v, SparseFIRMap) or _is_sparse_fir(v) for v in given.values())
        for name, value in given.items():
            if self.sparse:  # large localized designs: never densify
                fir = value if isinstance(value, SparseFIRMap) else SparseFIRMap(
                    value if _is_sparse_fir(value) else list(_fir(value, name)))
            else:
                fir = _fir(value, name)
            setattr(self, name, fir)
        taps, n, _ = self.phi_xx.shape
        m, p = self.phi_uy.shape[1:]
        want = {"phi_xx": (taps, n, n), "phi_ux": (taps, m, n), "phi_xy": (taps, n, p), "phi_uy": (taps, m, p)}
        shapes = {name: getattr(self, name).shape for name in want}
        for name, shape in want.items():
            if shapes[name] != shape:
                given = ", ".join(f"{k} {v}" for k, v in shapes.items())
                raise DimensionError(
                    f"the maps do not fit together: phi_xx must be (T+1, n, n), phi_ux (T+1, m, n), phi_xy "
                    f"(T+1, n, p) and phi_uy (T+1, m, p) with the same T+1, n, m, p; got {given}."
                )
        if D22 is None:
            self.D22 = sp.csr_array((p, m)) if self.sparse else readonly(np.zeros((p, m)))
        else:  # checked like the plant's matrices: a string, a ragged list or a NaN is refused by name
            D22 = as_matrix(D22, "D22", shape=(p, m), allow_sparse=self.sparse)
            self.D22 = sp.csr_array(D22) if self.sparse else D22
        self.horizon, self.n_states_plant = taps - 1, n
        self.n_measurements, self.n_controls = p, m
        uy0 = self.phi_uy.taps[0] if self.sparse else self.phi_uy[0]
        self._uy0 = uy0
        loop = uy0 @ self.D22
        try:
            if self.sparse:
                loop = sp.csr_array(loop)
                self._mi = None if loop.nnz == 0 else np.linalg.inv(np.eye(m) + loop.toarray())
            else:
                self._mi = np.linalg.inv(np.eye(m) + loop)
        except np.linalg.LinAlgError:
            raise InvalidValueError("I + Phi_uy[0] D22 is singular: the loop is ill-posed.") from None
        sparse = self.sparse
        self._hux = stack_taps(self.phi_ux, 1, sparse=sparse)  # m x T n    (beta[t], ..., beta[t-T+1])
        self._huy = stack_taps(self.phi_uy, 1, sparse=sparse)  # m x T p    (ybar[t-1], ..., ybar[t-T])
        self._hxx = stack_taps(self.phi_xx, 2, sparse=sparse)  # n x (T-1) n (beta[t], ..., beta[t-T+2])
        self._hxy = stack_taps(self.phi_xy, 1, sparse=sparse)  # n x T p    (ybar[t], ..., ybar[t-T+1])
        self.reset()

    def _init_arguments(self) -> dict[str, Any]:
        return {
            "phi_xx": self.phi_xx,
            "phi_ux": self.phi_ux,
            "phi_xy": self.phi_xy,
            "phi_uy": self.phi_uy,
            "D22": self.D22,
        }

    def reset(self) -> None:
        T, n, p = self.horizon, self.n_states_plant, self.n_measurements
        self._beta = np.zeros(T * n)  # beta[t], ..., beta[t-T+1]
        self._ybar = np.zeros(T * p)  # ybar[t-1], ..., ybar[t-T]

    def output(self, y: np.ndarray) -> np.ndarray:
        y = as_step_vector(y, "y", self.n_measurements)
        up = self._hux @ self._beta + self._huy @ self._ybar + self._uy0 @ y
        return up if self._mi is None else self._mi @ up

    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        n, p = self.n_states_plant, self.n_measurements
        y, u = as_step_vector(y, "y", p), as_step_vector(u, "u", self.n_controls)
        ybar_t = y - self.D22 @ u
        ybars = np.concatenate([ybar_t, self._ybar[:-p]]) if p else self._ybar
        beta_next = -self._hxx @ self._beta[: (self.horizon - 1) * n] - self._hxy @ ybars
        self._beta = np.concatenate([beta_next, self._beta[:-n]])
        self._ybar = ybars

    @property
    def feedthrough(self) -> np.ndarray:
        uy0 = self._uy0.toarray() if sp.issparse(self._uy0) else self._uy0
        return uy0 if self._mi is None else self._mi @ uy0

    def to_statespace(
        self, *, max_bytes: float | None = None, order: int | None = None, tol: float | None = None
    ) -> StateSpaceController:
        """Realization with state ``[beta[t]; ...; beta[t-T+1]; ybar[t-1]; ...; ybar[t-T]]`` (dense).

        ``order`` / ``tol`` return its balanced truncation instead (see
        :meth:`ControllerModel.to_statespace`, also for what its poles mean).
        For a python-control ``StateSpace`` use :meth:`to_control`. The memory
        of the ``T (n + p)``-state realization (and of a reduction) is estimated
        first; above ``max_bytes`` (default: the memory available now) it raises
        :class:`~slspy.ResourceLimitError` before allocating.
        """
        T, n, p = self.horizon, self.n_states_plant, self.n_measurements
        if order is not None or tol is not None:
            _check_order_arguments(order, tol, T * (n + p))
        _check_realization_memory(
            self, n_states=T * (n + p), n_in=p, n_out=self.n_controls, copies=3, per_tap=n + p, max_bytes=max_bytes
        )
        return export_statespace(self, n_states=T * (n + p), build=self._dense_realization, order=order, tol=tol,
                                 max_bytes=max_bytes)

    def _dense_realization(self) -> StateSpaceController:
        T, n, p = self.horizon, self.n_states_plant, self.n_measurements
        kb, ky = T * n, T * p
        dense = lambda M: M.toarray() if sp.issparse(M) else np.asarray(M)  # noqa: E731
        mi = np.eye(self.n_controls) if self._mi is None else self._mi
        hxx, hxy, D22 = dense(self._hxx), dense(self._hxy), dense(self.D22)
        Cu = mi @ np.hstack([dense(self._hux), dense(self._huy)])  # u = Cu xi + Du y
        Du = mi @ dense(self._uy0)
        # ybar_t = (I - D22 Du) y - D22 Cu xi
        Yxi = -D22 @ Cu
        Yy = np.eye(p) - D22 @ Du
        # ybars = [ybar_t; ybar[t-1..t-T+1]] ; beta_next = -Hxx beta[0:T-1] - Hxy ybars
        k = kb + ky
        sel_beta = np.zeros(((T - 1) * n, k))
        sel_beta[:, : (T - 1) * n] = np.eye((T - 1) * n)
        sel_yold = np.zeros(((T - 1) * p, k))
        sel_yold[:, kb : kb + (T - 1) * p] = np.eye((T - 1) * p)
        ybars_xi = np.vstack([Yxi, sel_yold])
        ybars_y = np.vstack([Yy, np.zeros(((T - 1) * p, p))])
        bnext_xi = -hxx @ sel_beta - hxy @ ybars_xi
        bnext_y = -hxy @ ybars_y
        A = np.vstack([bnext_xi, sel_beta, Yxi, sel_yold])
        B = np.vstack([bnext_y, np.zeros(((T - 1) * n, p)), Yy, np.zeros(((T - 1) * p, p))])
        return StateSpaceController(A=A, B=B, C=Cu, D=Du)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n={self.n_states_plant}, p={self.n_measurements}, m={self.n_controls}, "
            f"T={self.horizon})"
        )


register_controller(SLSStateFeedbackController)
register_controller(SLSOutputFeedbackController)
