"""Lowering: what each linear controller kind becomes in C (its matrices, state and function bodies).

:func:`_lowering` picks the lowering of a controller; each ``_lower_*`` returns a ``_Program`` that
:mod:`slspy.codegen._c_emit` prints. The recursions are described in :mod:`slspy.codegen.c`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.controllers.base import ControllerModel
from slspy.controllers.iop import IOPController
from slspy.controllers.linear import StateSpaceController, StaticController
from slspy.controllers.sls import SLSOutputFeedbackController, SLSStateFeedbackController
from slspy.exceptions import InvalidTypeError, InvalidValueError, NotSupportedError
from slspy.fir import stack_taps

#: A dense matrix with at most this fraction of non-zero entries is emitted in CSR form.
CSR_MAX_DENSITY = 0.3

# modes of the generated matrix-vector products: out = s, out += s, out -= s, out = -s
_SET, _ADD, _SUB, _NEG = 0, 1, 2, 3


# ---------------------------------------------------------------------------------------------- the program


@dataclass
class _Matrix:
    """One ``static const`` matrix: dense row-major, or CSR."""

    label: str
    rows: int
    cols: int
    dense: np.ndarray | None = None
    csr: sp.csr_array | None = None

    @property
    def stored(self) -> int:
        return int(self.csr.nnz) if self.csr is not None else self.rows * self.cols


@dataclass
class _Program:
    """What one controller becomes in C: its data, its state, and the bodies of its functions."""

    kind: str
    n_y: int
    n_u: int
    summary: list[str]
    matrices: list[_Matrix] = field(default_factory=list)
    state: list[tuple[str, int]] = field(default_factory=list)  # zeroed by reset
    scratch: list[tuple[str, int]] = field(default_factory=list)
    output: list[str] = field(default_factory=list)  # body of <name>_output(y, u)
    update: list[str] = field(default_factory=list)  # body of <name>_update(y, u)
    step: list[str] | None = None  # body of <name>_step(y, u); None: output, then update

    def matrix(self, label: str, value: Any, *, stored_sparse: bool) -> _Matrix:
        """Register ``value`` under ``label``; sparse when stored sparse or when few of its entries are non-zero."""
        if sp.issparse(value):
            csr = sp.csr_array(value, dtype=float)
            dense = None
        else:
            dense = np.asarray(value, dtype=float)
            csr = None
            if stored_sparse or (dense.size and np.count_nonzero(dense) <= CSR_MAX_DENSITY * dense.size):
                csr, dense = sp.csr_array(dense), None
        rows, cols = (csr if csr is not None else dense).shape
        data = csr.data if csr is not None else dense
        if data.size and not np.all(np.isfinite(data)):
            raise InvalidValueError(
                f"the controller's matrix {label} has NaN or infinite entries; C code needs finite data. "
                "Check the design that produced the controller."
            )
        entry = _Matrix(label=label, rows=int(rows), cols=int(cols), dense=dense, csr=csr)
        self.matrices.append(entry)
        return entry


def _mv(matrix: _Matrix, x: str, out: str, mode: int) -> str:
    """The C call ``out (mode) matrix @ x``."""
    if matrix.csr is not None:
        return (f"@_csr_mv({matrix.rows}, @_{matrix.label}_indptr, @_{matrix.label}_indices, "
                f"@_{matrix.label}_data, {x}, {out}, {mode});")
    return f"@_dense_mv({matrix.rows}, {matrix.cols}, @_{matrix.label}, {x}, {out}, {mode});"


def _copy(dst: str, src: str, count: int) -> list[str]:
    return [f"memcpy({dst}, {src}, {count} * sizeof(double));"] if count else []


def _shift(buffer: str, block: int, total: int) -> list[str]:
    """Move ``buffer[0 .. total-block)`` one block towards the end (the oldest block falls off)."""
    return [f"memmove({buffer} + {block}, {buffer}, {total - block} * sizeof(double));"] if total > block else []


# ---------------------------------------------------------------------------------------------- lowering


def _innovation(
    program: _Program, *, p: int, feedback: Any, output_now: Any, output_past: Any, m0_inverse: Any,
    stored_sparse: bool,
) -> None:
    """The innovation recursion (SLS state feedback, IOP): the same steps as ``InnovationRecursion``."""
    past = feedback.shape[1]
    F = program.matrix("F", feedback, stored_sparse=stored_sparse)
    G0 = program.matrix("G0", output_now, stored_sparse=stored_sparse)
    G = program.matrix("G", output_past, stored_sparse=stored_sparse)
    program.state.append(("past", past))
    program.scratch.append(("delta", p))
    innovation = []
    if m0_inverse is None:
        innovation += _copy("@_delta", "y", p) + [_mv(F, "@_past", "@_delta", _SUB)]
    else:
        M0i = program.matrix("M0inv", m0_inverse, stored_sparse=False)
        program.scratch.append(("residual", p))
        innovation += _copy("@_residual", "y", p) + [_mv(F, "@_past", "@_residual", _SUB),
                                                     _mv(M0i, "@_residual", "@_delta", _SET)]
    emit = [_mv(G0, "@_delta", "u", _SET), _mv(G, "@_past", "u", _ADD)]
    shift = (_shift("@_past", p, past) + _copy("@_past", "@_delta", p)) if past else []
    program.output = innovation + emit
    program.update = innovation + shift
    program.step = innovation + emit + shift  # delta computed once, as the Python recursion caches it


def _lower_sls_state(c: SLSStateFeedbackController) -> _Program:
    n, m, T = c.n_measurements, c.n_controls, c.horizon
    program = _Program(
        kind=type(c).__name__, n_y=n, n_u=m,
        summary=[f"SLS state feedback: n = {n} states, m = {m} inputs, horizon T = {T}, "
                 f"{'sparse (CSR)' if c.sparse else 'dense'} maps",
                 "delta[t] = x[t] - sum_{tau=2}^{T} Phi_x[tau] delta[t+1-tau]",
                 "u[t] = sum_{tau=1}^{T} Phi_u[tau] delta[t+1-tau]"],
    )
    _innovation(
        program, p=n, feedback=stack_taps(c.phi_x, 2, sparse=c.sparse), output_now=c.phi_u[1],
        output_past=stack_taps(c.phi_u, 2, sparse=c.sparse), m0_inverse=None, stored_sparse=c.sparse,
    )
    return program


def _lower_iop(c: IOPController) -> _Program:
    p, m, T = c.n_measurements, c.n_controls, c.horizon
    H = max(T, c.X.shape[0] - 1)
    program = _Program(
        kind=type(c).__name__, n_y=p, n_u=m,
        summary=[f"IOP controller K = Y X^-1: p = {p} measurements, m = {m} controls, {T + 1} taps of Y, "
                 f"{c.X.shape[0]} of X",
                 "beta[t] = X[0]^-1 (y[t] - sum_{k>=1} X[k] beta[t-k])",
                 "u[t] = sum_{k=0}^{T} Y[k] beta[t-k]"],
    )
    _innovation(
        program, p=p, feedback=stack_taps(c.X, 1, H + 1), output_now=c.Y[0], output_past=stack_taps(c.Y, 1, H + 1),
        m0_inverse=np.linalg.inv(c.X[0]), stored_sparse=False,
    )
    return program


def _lower_sls_output(c: SLSOutputFeedbackController) -> _Program:
    T, n, p, m, sparse = c.horizon, c.n_states_plant, c.n_measurements, c.n_controls, c.sparse
    program = _Program(
        kind=type(c).__name__, n_y=p, n_u=m,
        summary=[f"SLS output feedback: n = {n} plant states, p = {p} measurements, m = {m} controls, "
                 f"horizon T = {T}, {'sparse (CSR)' if sparse else 'dense'} maps",
                 "u[t] = Mi (sum_{tau=1}^{T} Phi_ux[tau] beta[t+1-tau] + sum_{tau=1}^{T} Phi_uy[tau] ybar[t-tau]",
                 "       + Phi_uy[0] y[t]),  Mi = (I + Phi_uy[0] D22)^-1",
                 "ybar[t] = y[t] - D22 u[t]",
                 "beta[t+1] = -sum_{tau=2}^{T} Phi_xx[tau] beta[t+2-tau] - sum_{tau=1}^{T} Phi_xy[tau] ybar[t+1-tau]"],
    )
    uy0 = c.phi_uy[0]
    # Mi exactly as the controller forms it (a sparse design without a loop through D22 has none)
    loop = uy0 @ c.D22
    if sparse:
        loop = sp.csr_array(loop)
        mi = None if loop.nnz == 0 else np.linalg.inv(np.eye(m) + loop.toarray())
    else:
        mi = np.linalg.inv(np.eye(m) + loop)
    hux = program.matrix("Hux", stack_taps(c.phi_ux, 1, sparse=sparse), stored_sparse=sparse)
    huy = program.matrix("Huy", stack_taps(c.phi_uy, 1, sparse=sparse), stored_sparse=sparse)
    u0 = program.matrix("Huy0", uy0, stored_sparse=sparse)
    hxx = program.matrix("Hxx", stack_taps(c.phi_xx, 2, sparse=sparse), stored_sparse=sparse)
    hxy = program.matrix("Hxy", stack_taps(c.phi_xy, 1, sparse=sparse), stored_sparse=sparse)
    d22 = program.matrix("D22", c.D22, stored_sparse=sparse)
    program.state += [("beta", T * n), ("ybar", T * p)]
    program.scratch += [("ybar_now", p), ("beta_next", n)]
    target = "u"
    if mi is not None:
        program.scratch.append(("u_loop", m))
        target = "@_u_loop"
    program.output = [_mv(hux, "@_beta", target, _SET), _mv(huy, "@_ybar", target, _ADD),
                      _mv(u0, "y", target, _ADD)]
    if mi is not None:
        program.output.append(_mv(program.matrix("Mi", mi, stored_sparse=False), "@_u_loop", "u", _SET))
    program.update = (
        _copy("@_ybar_now", "y", p) + [_mv(d22, "u", "@_ybar_now", _SUB)]
        + _shift("@_ybar", p, T * p) + _copy("@_ybar", "@_ybar_now", p)
        + [_mv(hxx, "@_beta", "@_beta_next", _NEG), _mv(hxy, "@_ybar", "@_beta_next", _SUB)]
        + _shift("@_beta", n, T * n) + _copy("@_beta", "@_beta_next", n)
    )
    return program


def _lower_statespace(c: StateSpaceController) -> _Program:
    k, p, m = c.n_states, c.n_measurements, c.n_controls
    program = _Program(
        kind=type(c).__name__, n_y=p, n_u=m,
        summary=[f"state-space controller: {k} states, p = {p} measurements, m = {m} controls",
                 "u[t] = C xi[t] + D y[t];  xi[t+1] = A xi[t] + B y[t]"],
    )
    A = program.matrix("A", c.A, stored_sparse=False)
    B = program.matrix("B", c.B, stored_sparse=False)
    C = program.matrix("C", c.C, stored_sparse=False)
    D = program.matrix("D", c.D, stored_sparse=False)
    program.state.append(("xi", k))
    program.scratch.append(("xi_next", k))
    program.output = [_mv(C, "@_xi", "u", _SET), _mv(D, "y", "u", _ADD)]
    program.update = [_mv(A, "@_xi", "@_xi_next", _SET), _mv(B, "y", "@_xi_next", _ADD)] + _copy(
        "@_xi", "@_xi_next", k)
    return program


def _lower_static(c: StaticController) -> _Program:
    program = _Program(
        kind=type(c).__name__, n_y=c.n_measurements, n_u=c.n_controls,
        summary=[f"static gain: p = {c.n_measurements} measurements, m = {c.n_controls} controls", "u[t] = K y[t]"],
    )
    program.output = [_mv(program.matrix("K", c.K, stored_sparse=False), "y", "u", _SET)]
    return program


#: The controller kinds with a C lowering; a subclass is lowered as its base when it overrides none of the methods.
_LOWERINGS: tuple[tuple[type, Callable[[Any], _Program]], ...] = (
    (SLSStateFeedbackController, _lower_sls_state),
    (SLSOutputFeedbackController, _lower_sls_output),
    (IOPController, _lower_iop),
    (StateSpaceController, _lower_statespace),
    (StaticController, _lower_static),
)


def _lowering(controller: Any) -> Callable[[Any], _Program]:
    if not isinstance(controller, ControllerModel):
        raise InvalidTypeError(
            f"to_c needs an slspy controller (a ControllerModel such as the one a synthesis returns); got "
            f"{type(controller).__name__}."
        )
    lowerings = dict(_LOWERINGS)
    kinds = ", ".join(k.__name__ for k in lowerings)
    for base in type(controller).__mro__:
        if base in lowerings:
            changed = [h for h in ("output", "update", "reset") if getattr(type(controller), h) is not getattr(base, h)]
            if changed:
                raise NotSupportedError(
                    f"{type(controller).__name__} overrides {', '.join(changed)} of {base.__name__}, so the C code "
                    f"of {base.__name__} would not do what it does; generate code for a {base.__name__} itself."
                )
            return lowerings[base]
    raise NotSupportedError(
        f"cannot generate C code for a {type(controller).__name__}: only linear controllers with a fixed "
        f"recursion can be generated ({kinds}). An MPC controller solves an optimization problem at every "
        "step; for a linear approximation export a StateSpaceController (controller.to_statespace())."
    )
