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
from typing import Any

from slspy._io import atomic_write, check_output_path
from slspy.codegen._c_emit import _header, _source
from slspy.codegen._c_lowering import CSR_MAX_DENSITY, _lowering
from slspy.controllers.base import ControllerModel
from slspy.exceptions import InvalidTypeError, InvalidValueError, OutputPathError

__all__ = ["to_c", "C_KEYWORDS", "CSR_MAX_DENSITY"]

#: The keywords of C99, C11 and C23 (a controller name must not be one of them).
C_KEYWORDS = frozenset(
    """auto break case char const continue default do double else enum extern float for goto if inline int
    long register restrict return short signed sizeof static struct switch typedef union unsigned void volatile
    while _Bool _Complex _Imaginary _Alignas _Alignof _Atomic _Generic _Noreturn _Static_assert _Thread_local
    alignas alignof bool constexpr false nullptr static_assert thread_local true typeof typeof_unqual _BitInt
    _Decimal32 _Decimal64 _Decimal128""".split()
)

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z", re.ASCII)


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

    See Also
    --------
    slspy.codegen.nodes.split : a localized controller as one controller per node.
    slspy.controllers.StateSpaceController : the realization of any linear controller.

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
