"""Benchmark plants for SLS-MPC: the CDC 2020 DLMPC chain of coupled pendula, the fast-SLS mass-spring chain."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, as_flag
from slspy.systems.lti import LTISystem

__all__ = ["pendulum_chain", "mass_spring_chain"]

_DT = 0.1
_SELF = np.array([[0.0, 1.0], [-3.0, -3.0]])
_NEIGHBOUR = np.array([[0.0, 0.0], [1.0, 1.0]])
_SPARSE_ABOVE = 100  # pendula; sparse=None picks scipy.sparse above this size


def pendulum_chain(n_pendula: int, *, sparse: Any = None) -> LTISystem:
    """A chain of ``n_pendula`` coupled pendula (Amo Alonso & Matni, CDC 2020), discretized at 0.1 s.

    Pendulum ``i`` has the states ``(theta_i, omega_i)`` (position, velocity),
    one actuator acting on its velocity, and is coupled to pendula ``i - 1``
    and ``i + 1``. In continuous time, with ``x = (theta_1, omega_1, ...)``,

    ``A_c[i, i] = [[0, 1], [-3, -3]]``, ``A_c[i, i +- 1] = [[0, 0], [1, 1]]``,
    ``B_c[i] = [0, 1]'``,

    and the plant is its forward-Euler discretization with ``dt = 0.1``:
    ``A = I + dt A_c``, ``B2 = dt B_c``. So each diagonal block of ``A`` is
    ``[[1, 0.1], [-0.3, 0.7]]`` and each neighbour block ``[[0, 0], [0.1, 0.1]]``
    (the same block for the end pendula, which have one neighbour). This is
    the convention of the ``pendula5`` / ``pendula10`` / ``pendula25``
    examples of SLS-MATLAB's DLMPC scripts (the repository's
    ``examples/data/mpc_examples.json`` holds their ``A`` and ``B2``, equal to
    these entry by entry; ``tests/mpc/test_dlmpc.py`` checks it).

    ``B1 = I`` (a disturbance on every state), ``C1 = [I; 0]``,
    ``D12 = [0; I]``, state feedback, sampling time ``dt = 0.1`` s.

    Parameters
    ----------
    n_pendula : int
        Number of pendula (>= 1); the plant has ``2 n_pendula`` states and
        ``n_pendula`` inputs.
    sparse : bool or None
        Return scipy.sparse matrices (True), dense arrays (False), or choose
        (None: sparse above 100 pendula).

    Returns
    -------
    LTISystem
        With ``dt = 0.1``.

    Examples
    --------
    >>> from slspy.mpc.plants import pendulum_chain
    >>> sys = pendulum_chain(3)
    >>> sys.A.shape, sys.B2.shape, sys.dt
    ((6, 6), (6, 3), 0.1)
    """
    n_pendula = as_count(n_pendula, "n_pendula", minimum=1)
    sparse = n_pendula > _SPARSE_ABOVE if sparse is None else as_flag(sparse, "sparse")
    eye_p = sp.identity(n_pendula, format="csr")
    shift = sp.diags([np.ones(n_pendula - 1), np.ones(n_pendula - 1)], [-1, 1], shape=(n_pendula, n_pendula))
    a_c = sp.kron(eye_p, _SELF) + sp.kron(shift, _NEIGHBOUR)
    n = 2 * n_pendula
    A = sp.csr_array(sp.identity(n) + _DT * a_c)
    A.eliminate_zeros()
    B2 = sp.csr_array(sp.kron(eye_p, np.array([[0.0], [_DT]])))
    B2.eliminate_zeros()
    eye_n = sp.identity(n, format="csr")
    C1 = sp.vstack([eye_n, sp.csr_array((n_pendula, n))], format="csr")
    D12 = sp.vstack([sp.csr_array((n, n_pendula)), sp.identity(n_pendula, format="csr")], format="csr")
    mats = dict(A=A, B1=eye_n, B2=B2, C1=C1, D12=D12)
    if not sparse:
        mats = {k: v.toarray() for k, v in mats.items()}
    return LTISystem(**mats, dt=_DT)


def mass_spring_chain(n_masses: int, *, dt: float = 0.1, stiffness: float = 10.0, damping: float = 2.0,
                      mass: float = 1.0) -> LTISystem:
    """The fast-SLS benchmark plant: ``n_masses`` masses in a row, linked by springs and dampers.

    Mass ``i`` has the states ``(p_i, v_i)`` (position, velocity) and a force
    ``u_i`` on it; spring ``k`` and damper ``c`` join each pair of neighbours,
    and the first mass is also joined to the ground on its left. The plant is
    the exact zero-order-hold discretization at ``dt`` (Leeman et al., "Fast
    System Level Synthesis: Robust Model Predictive Control using Riccati
    Recursions", 2024: ``m = 1``, ``k = 10``, ``c = 2``, ``dt = 0.1``), so ``A`` is
    dense: pass ``Locality(graph=...)`` with the physical coupling if you want
    locality. ``n_states = 2 n_masses``, ``n_inputs = n_masses``, ``B1 = I``.

    Examples
    --------
    >>> from slspy.mpc.plants import mass_spring_chain
    >>> plant = mass_spring_chain(10)
    >>> plant.n_states, plant.n_inputs, plant.dt
    (20, 10, 0.1)
    """
    import scipy.linalg as sla

    M = as_count(n_masses, "n_masses", minimum=1)
    n = 2 * M
    Ac, Bc = np.zeros((n, n)), np.zeros((n, M))
    for i in range(M):
        Ac[2 * i, 2 * i + 1] = 1.0
        for other in (i - 1, i + 1):
            if other == -1 or other < M:  # the ground on the left of the first mass; a neighbour otherwise
                Ac[2 * i + 1, 2 * i] -= stiffness / mass
                Ac[2 * i + 1, 2 * i + 1] -= damping / mass
                if other >= 0:
                    Ac[2 * i + 1, 2 * other] += stiffness / mass
                    Ac[2 * i + 1, 2 * other + 1] += damping / mass
        Bc[2 * i + 1, i] = 1.0 / mass
    big = sla.expm(np.block([[Ac, Bc], [np.zeros((M, n + M))]]) * float(dt))
    return LTISystem(A=big[:n, :n], B2=big[:n, n:], dt=float(dt))
