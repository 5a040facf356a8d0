"""The direct KKT solver (moved to :mod:`slspy.synthesis.core.kkt`; this name stays for compatibility)."""

from slspy.synthesis.core.kkt import solve_dense_equality_qp, solve_equality_qp

__all__ = ["solve_equality_qp", "solve_dense_equality_qp"]
