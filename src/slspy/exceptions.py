"""The exception and warning hierarchy of slspy.

Every error raised on purpose by the library derives from :class:`SLSpyError`.
Leaves also inherit the matching builtin, so ``except ValueError`` keeps
working for code that does not know about slspy.
"""

from __future__ import annotations

__all__ = [
    "SLSpyError",
    "DimensionError",
    "InvalidValueError",
    "NotSupportedError",
    "OutputPathError",
    "InfeasibleError",
    "UnboundedError",
    "SolverError",
    "ConvergenceError",
    "ConformanceError",
    "ResourceLimitError",
    "DataFileError",
    "DivergenceError",
    "SLSpyWarning",
    "InaccurateSolutionWarning",
    "StabilityWarning",
    "TruncationWarning",
    "DivergenceWarning",
    "DegenerateProblemWarning",
    "InvalidTypeError",
    "MissingDataFileError",
    "NodeProcessError",
    "LocalityWarning",
    "HorizonWarning",
]


class SLSpyError(Exception):
    """Root of every error that slspy raises on purpose.

    See Also
    --------
    slspy.exceptions.SLSpyWarning : the root of the warnings.

    Examples
    --------
    Catch every deliberate slspy error at once:

    >>> import slspy
    >>> try:
    ...     slspy.systems.chain(0)
    ... except slspy.SLSpyError as error:
    ...     print(type(error).__name__)
    InvalidValueError
    """


class DimensionError(SLSpyError, ValueError):
    """A matrix, signal or map has the wrong shape.

    See Also
    --------
    slspy.exceptions.InvalidValueError : right shape, value not allowed.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> try:
    ...     slspy.LTISystem(A=np.eye(2), B2=np.ones((3, 1)))
    ... except ValueError as error:  # also a ValueError
    ...     print(type(error).__name__, str(error)[:26])
    DimensionError B2 must have shape (2, 1)
    """


class InvalidValueError(SLSpyError, ValueError):
    """A value is of the right shape but not allowed (NaN, negative horizon, ...).

    See Also
    --------
    slspy.exceptions.InvalidTypeError : the wrong type rather than the wrong value.
    slspy.exceptions.DimensionError : the wrong shape.

    Examples
    --------
    >>> import slspy
    >>> try:
    ...     slspy.systems.chain(0)
    ... except ValueError as error:
    ...     print(type(error).__name__, error)
    InvalidValueError n must be an integer >= 1; got 0.
    """


class NotSupportedError(SLSpyError, NotImplementedError):
    """A module or option does not support the requested setting.

    For example an objective that only exists for state feedback, used on an
    output-feedback system.

    See Also
    --------
    slspy.exceptions.InvalidValueError : a setting that is never allowed.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.NotSupportedError, NotImplementedError)
    True
    """


class OutputPathError(SLSpyError, FileNotFoundError):
    """A file cannot be written where asked (for example the folder does not exist).

    See Also
    --------
    slspy.exceptions.DataFileError : a file that cannot be read back.

    Examples
    --------
    >>> import slspy
    >>> from slspy.codegen import to_c
    >>> try:
    ...     to_c(slspy.StaticController([[1.0]]), directory="/no/such/folder")
    ... except FileNotFoundError as error:
    ...     print(type(error).__name__)
    OutputPathError
    """


class InfeasibleError(SLSpyError):
    """The synthesis problem has no solution (the solver proved infeasibility).

    See Also
    --------
    slspy.exceptions.UnboundedError : the other way a problem has no optimum.
    slspy.exceptions.SolverError : the solver failed without a proof.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.InfeasibleError, slspy.SLSpyError)
    True
    """


class UnboundedError(SLSpyError):
    """The synthesis problem is unbounded.

    See Also
    --------
    slspy.exceptions.InfeasibleError : no feasible point at all.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.UnboundedError, slspy.SLSpyError)
    True
    """


class SolverError(SLSpyError, RuntimeError):
    """The solver failed, stopped early or returned an unusable answer.

    See Also
    --------
    slspy.exceptions.InfeasibleError : the solver proved that there is no solution.
    slspy.exceptions.InaccurateSolutionWarning : an answer that is usable but inaccurate.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.SolverError, RuntimeError)
    True
    """


class ConvergenceError(SLSpyError, RuntimeError):
    """An iteration (for example an algebraic loop) did not converge.

    See Also
    --------
    slspy.exceptions.SolverError : a failure of the optimization solver itself.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.ConvergenceError, RuntimeError)
    True
    """


class ResourceLimitError(SLSpyError, MemoryError):
    """A request would need more memory (or other resources) than the machine has.

    Raised before anything large is allocated; the message says how much was
    needed, how much is available and what to change (a smaller horizon, a
    locality constraint, another solve path).

    See Also
    --------
    slspy.sls.SLS : its ``memory_limit`` and ``time_limit`` refuse a solve before it starts.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.ResourceLimitError, MemoryError)
    True
    """


class DataFileError(InvalidValueError):
    """A file cannot be read back: missing, empty, truncated, corrupted, or not an slspy file of this kind.

    The message names the file and what is wrong with it (for example "bad CRC
    in member x.npy: the file is damaged; save it again").

    See Also
    --------
    slspy.exceptions.MissingDataFileError : the file does not exist at all.
    slspy.persistence.load : reads slspy files back.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import slspy
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "broken.npz"
    >>> _ = path.write_bytes(b"not an npz file")
    >>> try:
    ...     slspy.persistence.load(path)
    ... except slspy.DataFileError as error:
    ...     print(type(error).__name__)
    DataFileError
    """


class DivergenceError(SLSpyError, FloatingPointError):
    """A simulation diverged (a signal overflowed to inf or NaN) and the caller asked for an error.

    See Also
    --------
    slspy.exceptions.DivergenceWarning : the warning issued instead by default.
    slspy.simulation.Simulator : runs the simulations that can diverge.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.DivergenceError, FloatingPointError)
    True
    """


class NodeProcessError(SLSpyError, RuntimeError):
    """A node process failed, stopped answering or could not be started (the message names the node and step).

    Raised by the distributed controllers of :mod:`slspy.codegen.nodes`.

    See Also
    --------
    slspy.codegen.nodes.run_in_processes : runs one OS process per node and raises this when one fails.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.exceptions.NodeProcessError, RuntimeError)
    True
    """


class ConformanceError(SLSpyError, AssertionError):
    """A user-written component breaks the framework's contract.

    Raised by the checks in :mod:`slspy.testing`; the message names the
    component and the failed check. It is also an ``AssertionError``, so a
    failed check reads as a test failure under pytest.

    See Also
    --------
    slspy.testing.check_system : one of the checks that raise it.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.ConformanceError, AssertionError)
    True
    """


class SLSpyWarning(UserWarning):
    """Root of the warnings that slspy issues.

    See Also
    --------
    slspy.exceptions.SLSpyError : the root of the errors.

    Examples
    --------
    Turn every slspy warning into an error (as the test suite does):

    >>> import warnings
    >>> import slspy
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", slspy.SLSpyWarning)
    ...     try:
    ...         warnings.warn("degenerate", slspy.DegenerateProblemWarning)
    ...     except slspy.SLSpyWarning as caught:
    ...         print(type(caught).__name__)
    DegenerateProblemWarning
    """


class InaccurateSolutionWarning(SLSpyWarning):
    """The solver reports an inaccurate (but usable) solution.

    See Also
    --------
    slspy.exceptions.SolverError : raised when the answer is not usable at all.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.InaccurateSolutionWarning, slspy.SLSpyWarning)
    True
    """


class StabilityWarning(SLSpyWarning):
    """A design or a closed loop may be unstable.

    See Also
    --------
    slspy.analysis.check_closed_loop_stability : the check that issues it.
    slspy.exceptions.DivergenceWarning : the closed loop did blow up in a simulation.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.DivergenceWarning, slspy.StabilityWarning)
    True
    """


class TruncationWarning(SLSpyWarning):
    """A truncation cut off a non-negligible part of an impulse response.

    See Also
    --------
    slspy.systems.LTIFIRSystem.from_lti : truncates an impulse response to FIR taps.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.TruncationWarning, UserWarning)
    True
    """


class DivergenceWarning(StabilityWarning):
    """A simulation diverged: a signal grew past the representable range (inf or NaN).

    See Also
    --------
    slspy.exceptions.DivergenceError : the error a simulation raises instead when asked to.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.DivergenceWarning, slspy.SLSpyWarning)
    True
    """


class HorizonWarning(TruncationWarning):
    """The FIR horizon costs much more than the infinite-horizon optimum (``result.info["baseline_ratio"]``).

    Issued by :class:`~slspy.synthesis.sls.SLS` (see :mod:`slspy.synthesis.sls.baseline`).

    See Also
    --------
    slspy.exceptions.TruncationWarning : its parent, for FIR truncation in general.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.exceptions.HorizonWarning, slspy.exceptions.TruncationWarning)
    True
    """


class DegenerateProblemWarning(SLSpyWarning):
    """A problem is well-formed but degenerate, so its answer is probably not what was meant.

    For example an H2 objective on a system without disturbances or without
    performance outputs (the objective is identically 0), or a partition that
    leaves no ``z`` or no ``w``.

    See Also
    --------
    slspy.sls.H2 : an objective that is identically zero without ``w`` or ``z``.

    Examples
    --------
    >>> import slspy
    >>> issubclass(slspy.DegenerateProblemWarning, slspy.SLSpyWarning)
    True
    """


class InvalidTypeError(InvalidValueError, TypeError):
    """A value has the wrong type: a string, a boolean or an object where a number, a count or a flag is meant.

    Also a ``TypeError``, so code that checks types the builtin way keeps working.

    See Also
    --------
    slspy.exceptions.InvalidValueError : the right type, a value not allowed.

    Examples
    --------
    >>> import slspy
    >>> try:
    ...     slspy.systems.chain("3")
    ... except TypeError as error:  # also a TypeError and an InvalidValueError
    ...     print(type(error).__name__, isinstance(error, ValueError))
    InvalidTypeError True
    """


class MissingDataFileError(DataFileError, FileNotFoundError):
    """The file to load does not exist (also a ``FileNotFoundError``); the message names the path looked for.

    See Also
    --------
    slspy.exceptions.DataFileError : the file exists but cannot be read back.

    Examples
    --------
    >>> import slspy
    >>> try:
    ...     slspy.persistence.load("/no/such/file.npz")
    ... except FileNotFoundError as error:
    ...     print(type(error).__name__, isinstance(error, slspy.DataFileError))
    MissingDataFileError True
    """


class LocalityWarning(DegenerateProblemWarning):
    """A :class:`~slspy.synthesis.sls.Locality` constraint restricts (almost) nothing on the plant.

    Its graph is (nearly) complete, so the localized design is the centralized one at a higher cost.

    See Also
    --------
    slspy.sls.Locality : the constraint it warns about.
    slspy.exceptions.DegenerateProblemWarning : its base class.

    Examples
    --------
    A plant whose ``A`` couples every pair of states leaves the default graph complete:

    >>> import warnings
    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2, Locality, LocalityWarning
    >>> eye, zero = np.eye(4), np.zeros((4, 4))
    >>> dense = slspy.LTISystem(A=np.full((4, 4), 0.1), B1=eye, B2=eye, C1=np.vstack([eye, zero]),
    ...                         D12=np.vstack([zero, eye]))
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     _ = (SLS(horizon=5) + H2() + Locality(d=2)).solve(dense)
    >>> any(issubclass(w.category, LocalityWarning) for w in caught)
    True
    """
