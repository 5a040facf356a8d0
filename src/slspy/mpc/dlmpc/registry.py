"""Which DLMPC solver class handles a problem: the classes register themselves here (no module imports another
to choose it, so the nominal and robust solvers have no import cycle)."""

from __future__ import annotations

from typing import Any

__all__ = ["register_solver", "solver_class"]

_SOLVERS: dict[str, type] = {}  # filled by the solver modules as they are imported (the import lock serializes it)


def register_solver(kind: str) -> Any:
    """Class decorator: the solver for ``kind`` (``"nominal"``: no disturbance, ``"robust"``: a disturbance set)."""
    def register(cls: type) -> type:
        _SOLVERS[kind] = cls
        return cls

    return register


def solver_class(disturbance: Any) -> type:
    """The registered solver class for a problem with this ``disturbance`` (``None``: nominal)."""
    kind = "nominal" if disturbance is None else "robust"
    # importing any module of slspy.mpc.dlmpc runs its __init__, which imports (and so registers) both solvers
    return _SOLVERS[kind]
