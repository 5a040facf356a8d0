r"""C99 code for slspy's linear controllers: one ``.h``/``.c`` pair per controller.

The generated code does, for one sample, what :class:`~slspy.Simulator` does
with the Python controller: ``u = output(y)``, then ``update(y, u)``, with the
same operations in the same order (the same products, sums and shifts of the
same stored matrices). It is plain C99 in double precision: no dynamic
allocation, only ``<string.h>`` and ``<stdint.h>`` from libc, the internal
state in fixed-size ``static`` arrays and every matrix as ``static const``
data, printed with ``%.17g`` (so the C value is the same double). A map the
controller stores sparsely (a localized design, a :class:`~slspy.fir.SparseFIRMap`)
is emitted in CSR form (row pointers, column indices, values); a dense map
with at most :data:`CSR_MAX_DENSITY` of its entries non-zero is emitted in
CSR form too (the skipped terms are exact zeros), the others row-major.

How each controller kind is lowered (``y`` the measurement, ``u`` the control):

``SLSStateFeedbackController`` and ``IOPController``
    The innovation recursion of :mod:`slspy.controllers._innovation`, with
    the past ``[delta[t-1]; ...; delta[t-H]]`` (newest first) as the state:
    ``delta = M0^{-1} (y - F past)``, ``u = G0 delta + G past``, then the past
    is shifted by one sample and ``delta`` enters at the front. SLS state
    feedback has ``M0 = I`` (no product), ``F = [Phi_x[2] ... Phi_x[T]]``,
    ``G0 = Phi_u[1]``, ``G = [Phi_u[2] ... Phi_u[T]]``; IOP has ``M0 = X[0]``,
    ``F = [X[1] ...]``, ``G0 = Y[0]``, ``G = [Y[1] ...]``.
``SLSOutputFeedbackController``
    State ``beta[t], ..., beta[t-T+1]`` and ``ybar[t-1], ..., ybar[t-T]``;
    ``u = Mi (H_ux beta + H_uy ybar + Phi_uy[0] y)`` with
    ``Mi = (I + Phi_uy[0] D22)^{-1}`` (omitted when the controller omits it),
    then ``ybar[t] = y - D22 u`` enters the ``ybar`` history and
    ``beta[t+1] = -H_xx beta[t..t-T+2] - H_xy ybar[t..t-T+1]`` the ``beta`` one.
``StateSpaceController``
    ``u = C xi + D y``, then ``xi <- A xi + B y``.
``StaticController``
    ``u = K y``.

Other controllers (an MPC controller solves an optimization problem every
step; a user subclass may compute anything) raise
:class:`~slspy.NotSupportedError`, and so does a subclass of a built-in kind
that overrides ``output``, ``update`` or ``reset``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._io import atomic_write, check_output_path
from slspy.controllers.base import ControllerModel
from slspy.controllers.iop import IOPController
from slspy.controllers.linear import StateSpaceController, StaticController
from slspy.controllers.sls import SLSOutputFeedbackController, SLSStateFeedbackController
from slspy.exceptions import InvalidTypeError, InvalidValueError, NotSupportedError, OutputPathError
from slspy.fir import stack_taps

__all__ = ["to_c", "C_KEYWORDS", "CSR_MAX_DENSITY"]

#: A dense matrix with at most this fraction of non-zero entries is emitted in CSR form.
CSR_MAX_DENSITY = 0.3

#: The keywords of C99, C11 and C23 (a controller name must not be one of them).
C_KEYWORDS = frozenset(
    """auto break case char const continue default do double else enum extern float for goto if inline int
    long register restrict return short signed sizeof static struct switch typedef union unsigned void volatile
    while _Bool _Complex _Imaginary _Alignas _Alignof _Atomic _Generic _Noreturn _Static_assert _Thread_local
    alignas alignof bool constexpr false nullptr static_assert thread_local true typeof typeof_unqual _BitInt
    _Decimal32 _Decimal64 _Decimal128""".split()
)

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z", re.ASCII)
_NUMBERS_PER_LINE = 4
_INTEGERS_PER_LINE = 12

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


# ---------------------------------------------------------------------------------------------- emitting C


def _format_doubles(values: np.ndarray) -> list[str]:
    """``%.17g`` of each value, written as a double literal (``1`` becomes ``1.0``, ``-0`` stays ``-0.0``)."""
    out = [f"{v:.17g}" for v in values.tolist()]
    return [s if ("." in s or "e" in s) else s + ".0" for s in out]


def _array(ctype: str, name: str, items: list[str], per_line: int) -> str:
    if not items:  # C has no empty arrays: one unused element
        return f"static const {ctype} {name}[1] = {{0}};\n"
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return f"static const {ctype} {name}[{len(items)}] = {{\n    " + ",\n    ".join(lines) + "\n};\n"


def _emit_matrix(matrix: _Matrix, index_type: str) -> str:
    if matrix.csr is not None:
        csr = matrix.csr
        head = f"/* {matrix.label}: {matrix.rows} x {matrix.cols}, CSR with {csr.nnz} non-zeros */\n"
        return (
            head
            + _array(index_type, f"@_{matrix.label}_indptr", [str(v) for v in csr.indptr.tolist()], _INTEGERS_PER_LINE)
            + _array(index_type, f"@_{matrix.label}_indices", [str(v) for v in csr.indices.tolist()],
                     _INTEGERS_PER_LINE)
            + _array("double", f"@_{matrix.label}_data", _format_doubles(csr.data), _NUMBERS_PER_LINE)
        )
    head = f"/* {matrix.label}: {matrix.rows} x {matrix.cols}, dense, row-major */\n"
    return head + _array("double", f"@_{matrix.label}", _format_doubles(matrix.dense.ravel()), _NUMBERS_PER_LINE)


_STORE = r"""
/* out[i] = s, out[i] += s, out[i] -= s or out[i] = -s (mode 0..3), s = sum_j a[i][j] x[j] summed in storage order */
static void @_store(double *out, double s, int mode)
{
    switch (mode) {
    case 0: *out = s; break;
    case 1: *out += s; break;
    case 2: *out -= s; break;
    default: *out = -s; break;
    }
}

"""

_DENSE_MV = r"""
/* Four rows at a time, for four independent sums (each row is still summed from j = 0 up, in order). */
static void @_dense_mv(long rows, long cols, const double *a, const double *x, double *out, int mode)
{
    const long blocked = rows - rows % 4;
    long i, j;
    for (i = 0; i < blocked; i += 4) {
        const double *r0 = a + i * cols, *r1 = r0 + cols, *r2 = r1 + cols, *r3 = r2 + cols;
        double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
        for (j = 0; j < cols; ++j) {
            const double xj = x[j];
            s0 += r0[j] * xj;
            s1 += r1[j] * xj;
            s2 += r2[j] * xj;
            s3 += r3[j] * xj;
        }
        @_store(out + i, s0, mode);
        @_store(out + i + 1, s1, mode);
        @_store(out + i + 2, s2, mode);
        @_store(out + i + 3, s3, mode);
    }
    for (i = blocked; i < rows; ++i) {
        const double *row = a + i * cols;
        double s = 0.0;
        for (j = 0; j < cols; ++j) {
            s += row[j] * x[j];
        }
        @_store(out + i, s, mode);
    }
}

"""

_CSR_MV = r"""
static void @_csr_mv(long rows, const @_index *indptr, const @_index *indices, const double *data,
                     const double *x, double *out, int mode)
{
    long i, k;
    for (i = 0; i < rows; ++i) {
        double s = 0.0;
        for (k = (long)indptr[i]; k < (long)indptr[i + 1]; ++k) {
            s += data[k] * x[indices[k]];
        }
        @_store(out + i, s, mode);
    }
}
"""


def _uses(program: _Program, what: str) -> bool:
    return any(what in line for line in program.output + program.update + (program.step or []))


def _function(signature: str, body: list[str], unused: tuple[str, ...] = ()) -> str:
    lines = [f"    (void){v};" for v in unused] + [f"    {line}" for line in body]
    return f"{signature}\n{{\n" + "\n".join(lines) + ("\n" if lines else "") + "}\n"


def _unused(body: list[str], names: tuple[str, ...]) -> tuple[str, ...]:
    text = "\n".join(body)
    return tuple(v for v in names if not re.search(rf"\b{v}\b", text))


def _source(program: _Program, name: str, header: str) -> str:
    biggest = max([int(m.csr.nnz) for m in program.matrices if m.csr is not None] + [0])
    widest = max([m.cols for m in program.matrices if m.csr is not None] + [0])
    index_type = "int32_t" if max(biggest, widest) < 2**31 - 1 else "int64_t"
    parts = [
        f"/* {name}.c: generated by slspy from a {program.kind}; do not edit.\n *\n"
        + "".join(f" * {line}\n" for line in program.summary)
        + f" *\n * {sum(m.stored for m in program.matrices)} stored numbers, "
        f"{sum(s for _, s in program.state)} doubles of state. One call of {name}_step is one sample:\n"
        f" * u = output(y), then update(y, u), as slspy.Simulator runs the Python controller.\n */\n",
        f'#include <stdint.h>\n#include <string.h>\n\n#include "{header}"\n',
    ]
    if program.matrices:
        parts.append(f"\ntypedef {index_type} @_index;\n")
        parts.append(_STORE)
        helpers = (("@_dense_mv", _DENSE_MV), ("@_csr_mv", _CSR_MV))
        parts += [code for helper, code in helpers if _uses(program, helper)]
        parts.append("\n/* ---- data ---- */\n")
        parts += [_emit_matrix(m, "@_index") for m in program.matrices]
    parts.append("\n/* ---- state (zero at load and after reset) and work space ---- */\n")
    for label, size in program.state + program.scratch:
        parts.append(f"static double @_{label}[{max(size, 1)}];\n")
    parts.append("\n")
    reset = [f"for (i = 0; i < {size}; ++i) @_{label}[i] = 0.0;" for label, size in program.state if size]
    parts.append(_function("void @_reset(void)", (["long i;"] if reset else []) + reset))
    parts.append("\n")
    parts.append(_function("void @_output(const double *y, double *u)", program.output,
                           _unused(program.output, ("y", "u"))))
    parts.append("\n")
    parts.append(_function("void @_update(const double *y, const double *u)", program.update,
                           _unused(program.update, ("y", "u"))))
    parts.append("\n")
    step = program.step if program.step is not None else ["@_output(y, u);", "@_update(y, u);"]
    parts.append(_function("void @_step(const double *y, double *u)", step, _unused(step, ("y", "u"))))
    parts.append(f"\nint @_n_y(void)\n{{\n    return {program.n_y};\n}}\n")
    parts.append(f"\nint @_n_u(void)\n{{\n    return {program.n_u};\n}}\n")
    return "".join(parts).replace("@_", f"{name}_")


def _header(program: _Program, name: str) -> str:
    guard = f"SLSPY_GENERATED_{name}_H"
    return (
        f"/* {name}.h: generated by slspy from a {program.kind} ({program.n_y} measurements in, "
        f"{program.n_u} controls out); do not edit. */\n"
        f"#ifndef {guard}\n#define {guard}\n\n#ifdef __cplusplus\nextern \"C\" {{\n#endif\n\n"
        f"#define {name}_N_Y {program.n_y}\n#define {name}_N_U {program.n_u}\n\n"
        f"/* Zero the internal state (it is zero when the program starts). */\n"
        f"void {name}_reset(void);\n"
        f"/* One sample: u = output(y), then update(y, u). y has {name}_N_Y entries (the state for state\n"
        f"   feedback), u receives {name}_N_U; they must not overlap. */\n"
        f"void {name}_step(const double *y, double *u);\n"
        f"/* The two halves of a step, for a loop that settles y and u itself (a plant with D22 != 0):\n"
        f"   output does not change the state; update advances it with the settled y and u. */\n"
        f"void {name}_output(const double *y, double *u);\n"
        f"void {name}_update(const double *y, const double *u);\n"
        f"int {name}_n_y(void);\n"
        f"int {name}_n_u(void);\n\n"
        f"#ifdef __cplusplus\n}}\n#endif\n\n#endif\n"
    )


# ---------------------------------------------------------------------------------------------- the entry point


def _check_name(name: Any) -> str:
    if not isinstance(name, str):
        raise InvalidTypeError(f"name must be a string (a C identifier such as 'ctrl'); got {type(name).__name__}.")
    if not _IDENTIFIER.match(name):
        raise InvalidValueError(
            f"name must be a C identifier (ASCII letters, digits and '_', not starting with a digit), as it "
            f"prefixes the C functions ({name}_step, ...); got {name!r}. Use for example 'ctrl'."
        )
    if name in C_KEYWORDS:
        raise InvalidValueError(f"name {name!r} is a C keyword; choose another name, for example 'ctrl_{name}'.")
    if name.startswith("__") or (name[0] == "_" and name[1:2].isupper()):
        raise InvalidValueError(
            f"name {name!r} is reserved in C (it starts with '__' or '_' and a capital letter); remove the "
            "leading underscores."
        )
    return name


def _check_directory(directory: Any) -> str:
    try:
        folder = os.fspath(directory)
    except TypeError:
        raise InvalidTypeError(
            f"directory must be a string or os.PathLike (the folder to write into); got {type(directory).__name__}."
        ) from None
    if isinstance(folder, bytes):
        folder = os.fsdecode(folder)
    if not os.path.isdir(folder):
        what = "is a file, not a folder" if os.path.exists(folder) else "does not exist"
        raise OutputPathError(f"cannot write C code into {folder!r}: it {what}; create the folder first.")
    return folder


def to_c(controller: ControllerModel, *, name: str = "ctrl", directory: str | os.PathLike = ".") -> tuple[str, str]:
    r"""Write C99 code of ``controller`` as ``<name>.h`` and ``<name>.c`` in ``directory``.

    The C code does what one :class:`~slspy.Simulator` sample does with the
    Python controller, ``u = output(y)`` then ``update(y, u)``, with the same
    operations on the same stored numbers (see :mod:`slspy.codegen.c` for the
    recursion of each controller kind). It needs a C99 compiler and libc
    only: no dynamic allocation, fixed-size ``static`` state, the matrices as
    ``static const`` data printed with ``%.17g`` (the same doubles), sparse
    (CSR) where the controller stores its maps sparsely. The header declares

    .. code-block:: c

        void <name>_reset(void);                          /* zero the internal state */
        void <name>_step(const double *y, double *u);     /* one sample: y -> u, then advance */
        void <name>_output(const double *y, double *u);   /* u for y, no state change */
        void <name>_update(const double *y, const double *u);  /* advance with the settled y, u */
        int  <name>_n_y(void);  int <name>_n_u(void);     /* also the macros <name>_N_Y, <name>_N_U */

    For state feedback ``y`` is the state. The state is zero when the program
    starts. The generated functions are not reentrant (one controller per
    name and program).

    Parameters
    ----------
    controller : ControllerModel
        An :class:`~slspy.controllers.sls.SLSStateFeedbackController`,
        :class:`~slspy.controllers.sls.SLSOutputFeedbackController`,
        :class:`~slspy.controllers.iop.IOPController`,
        :class:`~slspy.controllers.StateSpaceController` or
        :class:`~slspy.controllers.StaticController` (or a subclass that
        overrides none of ``output``, ``update``, ``reset``).
    name : str, default ``"ctrl"``
        A C identifier, not a C keyword nor a reserved name; it names the
        files and prefixes every C symbol.
    directory : str or os.PathLike, default ``"."``
        An existing, writable folder.

    Returns
    -------
    (str, str)
        The paths of the header and of the source written.

    Raises
    ------
    InvalidTypeError
        ``controller`` is not a controller, or ``name`` / ``directory`` has the wrong type.
    InvalidValueError
        ``name`` is not a C identifier, is a keyword or is reserved.
    NotSupportedError
        A controller kind without a fixed linear recursion (an MPC controller, a user subclass).
    OutputPathError
        ``directory`` is missing, not a folder or not writable.

    Notes
    -----
    The code is built in memory first, then each file is written atomically
    (a temporary file, then a rename); when the second write fails the first
    file is put back as it was, so an error leaves no new or half-written file.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import slspy
    >>> from slspy.codegen import to_c
    >>> controller = slspy.StaticController([[1.0, -0.5]])
    >>> h, c = to_c(controller, name="gain", directory=tempfile.mkdtemp())
    >>> pathlib.Path(h).name, pathlib.Path(c).name
    ('gain.h', 'gain.c')
    >>> "void gain_step(const double *y, double *u);" in pathlib.Path(h).read_text()
    True

    Compile the pair with ``cc -O2 -std=c99 -c gain.c`` and call ``gain_step``
    from the C loop (``docs/deploying.md`` has the worked example).
    """
    lower = _lowering(controller)
    name = _check_name(name)
    folder = _check_directory(directory)
    h_path = check_output_path(os.path.join(folder, f"{name}.h"))
    c_path = check_output_path(os.path.join(folder, f"{name}.c"))
    program = lower(controller)
    header = _header(program, name)
    source = _source(program, name, f"{name}.h")

    previous = None
    if os.path.isfile(h_path):
        with open(h_path, "rb") as handle:
            previous = handle.read()
    atomic_write(h_path, lambda handle: handle.write(header), binary=False)
    try:
        atomic_write(c_path, lambda handle: handle.write(source), binary=False)
    except BaseException:
        # put the header back as it was: no new file is left behind
        if previous is None:
            if os.path.exists(h_path):
                os.remove(h_path)
        else:
            atomic_write(h_path, lambda handle: handle.write(previous), binary=True)
        raise
    return h_path, c_path
