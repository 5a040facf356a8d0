"""Plant generators: the paper's chain and other networked test plants."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count
from slspy.systems.lti import LTISystem

__all__ = ["chain"]


def _fully_actuated(A, *, sparse: bool) -> LTISystem:
    n = A.shape[0]
    if sparse:
        eye = sp.identity(n, format="csr")
        zero = sp.csr_array((n, n))
        return LTISystem(
            A=sp.csr_array(A), B1=eye, B2=eye, C1=sp.vstack([eye, zero], format="csr"),
            D12=sp.vstack([zero, eye], format="csr"),
        )
    eye, zero = np.eye(n), np.zeros((n, n))
    return LTISystem(A=A, B1=eye, B2=eye, C1=np.vstack([eye, zero]), D12=np.vstack([zero, eye]))


def chain(n: int = 10, *, diagonal: float = 0.3, corner: float = 0.4, coupling: float = 0.1, sparse: bool = False) -> LTISystem:
    """The paper's chain: a tridiagonal, fully actuated plant.

    ``A`` has ``corner`` (0.4) at the two end nodes, ``diagonal`` (0.3) on the
    rest of the diagonal and ``coupling`` (0.1) off the diagonal; its spectral
    radius is 0.5 with the defaults. ``B1 = B2 = I``, ``C1 = [I; 0]``,
    ``D12 = [0; I]``, state feedback, zero initial state.
    """
    n = as_count(n, "n", minimum=1)
    main = np.full(n, float(diagonal))
    main[0] = main[-1] = float(corner)
    off = np.full(n - 1, float(coupling))
    A = sp.diags([off, main, off], [-1, 0, 1], format="csr")
    return _fully_actuated(A if sparse else A.toarray(), sparse=sparse)
