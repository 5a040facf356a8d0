"""Executors (moved to :mod:`slspy.synthesis.core.executors`; this name stays for compatibility)."""

from slspy.synthesis.core.executors import (  # noqa: F401
    DaskExecutor,
    Executor,
    ProcessExecutor,
    SerialExecutor,
    make_executor,
    single_threaded,
)

__all__ = ["Executor", "SerialExecutor", "ProcessExecutor", "DaskExecutor", "make_executor", "single_threaded"]
