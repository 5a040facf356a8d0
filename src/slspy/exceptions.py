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
    """Root of every error that slspy raises on purpose."""


class DimensionError(SLSpyError, ValueError):
    """A matrix, signal or map has the wrong shape."""


class InvalidValueError(SLSpyError, ValueError):
    """A value is of the right shape but not allowed (NaN, negative horizon, ...)."""


class NotSupportedError(SLSpyError, NotImplementedError):
    """A module or option does not support the requested setting.

    For example an objective that only exists for state feedback, used on an
    output-feedback system.
    """


class OutputPathError(SLSpyError, FileNotFoundError):
    """A file cannot be written where asked (for example the folder does not exist)."""


class InfeasibleError(SLSpyError):
    """The synthesis problem has no solution (the solver proved infeasibility)."""


class UnboundedError(SLSpyError):
    """The synthesis problem is unbounded."""


class SolverError(SLSpyError, RuntimeError):
    """The solver failed, stopped early or returned an unusable answer."""


class ConvergenceError(SLSpyError, RuntimeError):
    """An iteration (for example an algebraic loop) did not converge."""


class ResourceLimitError(SLSpyError, MemoryError):
    """A request would need more memory (or other resources) than the machine has.

    Raised before anything large is allocated; the message says how much was
    needed, how much is available and what to change (a smaller horizon, a
    locality constraint, another solve path).
    """


class DataFileError(InvalidValueError):
    """A file cannot be read back: missing, empty, truncated, corrupted, or not an slspy file of this kind.

    The message names the file and what is wrong with it (for example "bad CRC
    in member x.npy: the file is damaged; save it again").
    """


class DivergenceError(SLSpyError, FloatingPointError):
    """A simulation diverged (a signal overflowed to inf or NaN) and the caller asked for an error."""


class NodeProcessError(SLSpyError, RuntimeError):
    """A node process failed, stopped answering or could not be started (the message names the node and step).

    Raised by the distributed controllers of :mod:`slspy.codegen.nodes`.
    """


class ConformanceError(SLSpyError, AssertionError):
    """A user-written component breaks the framework's contract.

    Raised by the checks in :mod:`slspy.testing`; the message names the
    component and the failed check. It is also an ``AssertionError``, so a
    failed check reads as a test failure under pytest.
    """


class SLSpyWarning(UserWarning):
    """Root of the warnings that slspy issues."""


class InaccurateSolutionWarning(SLSpyWarning):
    """The solver reports an inaccurate (but usable) solution."""


class StabilityWarning(SLSpyWarning):
    """A design or a closed loop may be unstable."""


class TruncationWarning(SLSpyWarning):
    """A truncation cut off a non-negligible part of an impulse response."""


class DivergenceWarning(StabilityWarning):
    """A simulation diverged: a signal grew past the representable range (inf or NaN)."""


class HorizonWarning(TruncationWarning):
    """The FIR horizon costs much more than the infinite-horizon optimum (``result.info["baseline_ratio"]``).

    Issued by :class:`~slspy.synthesis.sls.SLS` (see :mod:`slspy.synthesis.sls.baseline`).
    """


class DegenerateProblemWarning(SLSpyWarning):
    """A problem is well-formed but degenerate, so its answer is probably not what was meant.

    For example an H2 objective on a system without disturbances or without
    performance outputs (the objective is identically 0), or a partition that
    leaves no ``z`` or no ``w``.
    """


class InvalidTypeError(InvalidValueError, TypeError):
    """A value has the wrong type: a string, a boolean or an object where a number, a count or a flag is meant.

    Also a ``TypeError``, so code that checks types the builtin way keeps working.
    """


class MissingDataFileError(DataFileError, FileNotFoundError):
    """The file to load does not exist (also a ``FileNotFoundError``); the message names the path looked for."""


class LocalityWarning(DegenerateProblemWarning):
    """A :class:`~slspy.synthesis.sls.Locality` constraint restricts (almost) nothing on the plant.

    Its graph is (nearly) complete, so the localized design is the centralized one at a higher cost.
    """
