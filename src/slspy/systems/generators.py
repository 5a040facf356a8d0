"""Plant generators: the paper's chain and other chains; the grids (:mod:`slspy.systems._networks`) re-exported."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy._validation import as_count, as_flag, as_positive_float, as_real
from slspy.exceptions import InvalidValueError
from slspy.systems._generator_helpers import (
    _actuator_matrix,
    _as_rng,
    _assemble,
    _check_size,
    _fully_actuated,
    _Partial,
    _tridiagonal_radius,
)
from slspy.systems._networks import grid_2d, power_grid
from slspy.systems.lti import LTISystem

la = lazy_module("scipy.linalg")

__all__ = ["chain", "doubly_stochastic_chain", "random_chain", "grid_2d", "power_grid"]


def chain(
    n: int = 10,
    *,
    diagonal: float = 0.3,
    corner: float = 0.4,
    coupling: float = 0.1,
    sparse: bool = False,
    actuator_density: float = 1.0,
    sensor_density: float | None = None,
    placement: str = "even",
    rng: Any = None,
    process_noise: float = 1.0,
    measurement_noise: float | None = None,
) -> LTISystem:
    """The paper's chain: a tridiagonal plant, fully actuated by default, optionally with partial sensing.

    ``A`` has ``corner`` (0.4) at the two end nodes, ``diagonal`` (0.3) on the
    rest of the diagonal and ``coupling`` (0.1) off the diagonal; its spectral
    radius is 0.5 with the defaults. With the defaults: ``B1 = B2 = I``,
    ``C1 = [I; 0]``, ``D12 = [0; I]``, state feedback, zero initial state.

    Parameters
    ----------
    n : int, default 10
        Number of nodes (states), at least 1.
    diagonal, corner, coupling : float
        The entries of ``A`` above.
    sparse : bool, default False
        Build scipy.sparse matrices.
    actuator_density : float, default 1.0
        Fraction in ``(0, 1]`` of the nodes with an actuator (as the SLS-MATLAB
        toolbox's ``actDens``): ``max(1, round(density * n))`` nodes, placed by
        ``placement``; ``B2`` has the column ``e_i`` per actuated node ``i``
        (sorted), ``D12 = [0; I]`` one row per actuator.
    sensor_density : float, optional
        Fraction in ``(0, 1]`` of the nodes with a sensor, placed the same
        way; ``C2`` has the row ``e_i'`` per sensed node. Given, the plant is
        output feedback with the paper's noise model
        ``B1 = [process_noise I, 0]``, ``D21 = [0, measurement_noise I]``
        (``w = [process noise; sensor noise]``, ``n + p`` entries), ``D22 = 0``.
        ``None`` (the default): state feedback, ``B1 = process_noise I``.
    placement : {"even", "random"}, default "even"
        ``"even"``: the nodes ``round(linspace(0, n - 1, k))`` (evenly spread,
        always including node 0, deterministic); ``"random"``: ``k`` nodes
        drawn without replacement by ``rng`` (actuators first, then sensors).
    rng : None, int, SeedSequence or numpy Generator, optional
        Source of the ``"random"`` placement.
    process_noise : float, default 1.0
        ``>= 0``, the scale of the process noise in ``B1``.
    measurement_noise : float, optional
        ``>= 0``, the sensor noise level ``sigma`` in ``D21`` (default 1.0);
        only with ``sensor_density``.

    Returns
    -------
    LTISystem

    See Also
    --------
    doubly_stochastic_chain : the same chain with any spectral radius and coupling.
    slspy.systems.grid_2d : the two-dimensional analogue.
    slspy.systems.LTISystem : the plant it returns.

    Notes
    -----
    With ``coupling != 0`` the pair ``(A, e_0)`` is controllable and
    ``(A, e_0')`` observable (the Krylov matrix of a tridiagonal matrix from
    its first node is triangular with the products of the couplings on its
    diagonal), so the ``"even"`` placement, which always includes node 0,
    gives a controllable and, with sensors, observable plant.

    Examples
    --------
    >>> import slspy
    >>> plant = slspy.systems.chain(10, actuator_density=0.5, sensor_density=0.5, measurement_noise=0.1)
    >>> plant.n_inputs, plant.n_outputs, plant.n_disturbances, plant.state_feedback
    (5, 5, 15, False)
    """
    n = as_count(n, "n", minimum=1)
    diagonal, corner, coupling = (as_real(v, k) for k, v in
                                  (("diagonal", diagonal), ("corner", corner), ("coupling", coupling)))
    sparse = as_flag(sparse, "sparse")
    partial = _Partial.parse(n, actuator_density=actuator_density, sensor_density=sensor_density,
                             placement=placement, rng=rng, process_noise=process_noise,
                             measurement_noise=measurement_noise)
    _check_size(n, sparse=sparse, what="chain")
    main = np.full(n, diagonal)
    main[0] = main[-1] = corner
    off = np.full(n - 1, coupling)
    A = sp.diags([off, main, off], [-1, 0, 1], format="csr")
    if partial.default:
        return _fully_actuated(A if sparse else A.toarray(), sparse=sparse)
    return partial.assemble(sp.csr_array(A), sparse=sparse)


# -- the generators ------------------------------------------------------------------


def doubly_stochastic_chain(
    n: int,
    *,
    spectral_radius: float = 0.5,
    coupling: float = 0.2,
    actuator_density: float = 1.0,
    rng: Any = None,
    sparse: bool = False,
) -> LTISystem:
    r"""A chain whose ``A`` is a scaled doubly stochastic tridiagonal matrix.

    .. math::

        A = \rho\, S, \qquad S_{i,i\pm1} = c, \quad S_{ii} = 1 - c\,(\text{number of neighbours of } i),

    so every row and every column of ``S`` sums to 1 and, for ``0 <= c <= 1/2``,
    ``S`` is non-negative with Perron eigenvector ``1``: the spectral radius of
    ``A`` is exactly ``rho`` (every row and column of ``A`` sums to ``rho``).
    With the defaults (``rho = 0.5``, ``c = 0.2``, full actuation) this is the
    paper's plant, :func:`chain`.

    Parameters
    ----------
    n : int
        Number of nodes (states), at least 1.
    spectral_radius : float, default 0.5
        ``rho > 0``, the spectral radius of ``A``.
    coupling : float, default 0.2
        ``c`` in ``[0, 0.5]``, the off-diagonal entry of ``S`` (before scaling).
    actuator_density : float, default 1.0
        Fraction in ``(0, 1]`` of the nodes that carry an actuator:
        ``max(1, round(actuator_density * n))`` nodes, drawn without replacement
        by ``rng`` and sorted; ``B2`` has one column ``e_i`` per actuated node
        ``i``. With density 1 every node is actuated (``B2 = I``) and ``rng`` is
        not used.
    rng : None, int, SeedSequence or numpy Generator, optional
        Source of the actuator placement.
    sparse : bool, default False
        Build scipy.sparse matrices (never a dense ``n x n`` array).

    Returns
    -------
    LTISystem
        ``B1 = I``, ``C1 = [I; 0]``, ``D12 = [0; I]``, state feedback.

    See Also
    --------
    chain : the paper's plant, this chain with the defaults.
    random_chain : random tridiagonal coupling.

    Examples
    --------
    Every row of ``A`` sums to ``rho``, so ``rho`` is its spectral radius:

    >>> import numpy as np
    >>> import slspy
    >>> plant = slspy.systems.doubly_stochastic_chain(6, spectral_radius=0.9, coupling=0.3)
    >>> np.allclose(plant.A.sum(axis=1), 0.9), bool(np.isclose(max(abs(np.linalg.eigvals(plant.A))), 0.9))
    (True, True)
    """
    n = as_count(n, "n", minimum=1)
    rho = as_positive_float(spectral_radius, "spectral_radius")
    c = as_real(coupling, "coupling")
    if not 0.0 <= c <= 0.5:
        raise InvalidValueError(f"coupling must be in [0, 0.5] so that A stays non-negative; got {c}.")
    density = as_real(actuator_density, "actuator_density")
    if not 0.0 < density <= 1.0:
        raise InvalidValueError(f"actuator_density must be in (0, 1]; got {density}.")
    sparse = as_flag(sparse, "sparse")
    _check_size(n, sparse=sparse, what="doubly_stochastic_chain")
    gen = _as_rng(rng)
    neighbours = np.full(n, 2.0)
    neighbours[0] = neighbours[-1] = 1.0 if n > 1 else 0.0
    main = rho * (1.0 - c * neighbours)
    off = np.full(n - 1, rho * c)
    A = sp.diags_array([off, main, off], offsets=[-1, 0, 1], shape=(n, n), format="csr")
    if density == 1.0:
        nodes = np.arange(n)
    else:
        m = max(1, int(round(density * n)))
        nodes = np.sort(gen.choice(n, size=m, replace=False))
    return _assemble(A, _actuator_matrix(n, nodes), sparse=sparse)


def random_chain(n: int, *, rng: Any, spectral_radius: float | None = None, sparse: bool = False) -> LTISystem:
    """A fully actuated chain with seeded random tridiagonal coupling.

    The diagonal of ``A`` is drawn from ``U(-1, 1)`` and the two off-diagonals
    from ``U(0, 1)``; since the off-diagonal products are positive, ``A`` has
    real eigenvalues. With ``spectral_radius`` given, ``A`` is rescaled so its
    spectral radius is exactly that value (computed by tridiagonal bisection,
    so no dense matrix is formed).

    Parameters
    ----------
    n : int
        Number of nodes, at least 1.
    rng : None, int, SeedSequence or numpy Generator
        Source of the coefficients (required: pass a seed for reproducibility).
    spectral_radius : float, optional
        Target spectral radius ``> 0``; ``None`` keeps the raw draw.
    sparse : bool, default False
        Build scipy.sparse matrices.

    Returns
    -------
    LTISystem
        ``B1 = B2 = I``, ``C1 = [I; 0]``, ``D12 = [0; I]``, state feedback.

    See Also
    --------
    chain : the paper's deterministic chain.
    doubly_stochastic_chain : a chain with a given spectral radius in closed form.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> plant = slspy.systems.random_chain(8, rng=0, spectral_radius=1.2)
    >>> float(np.round(max(abs(np.linalg.eigvals(plant.A))), 12))
    1.2
    """
    n = as_count(n, "n", minimum=1)
    gen = _as_rng(rng)
    rho = None if spectral_radius is None else as_positive_float(spectral_radius, "spectral_radius")
    sparse = as_flag(sparse, "sparse")
    _check_size(n, sparse=sparse, what="random_chain")
    main = gen.uniform(-1.0, 1.0, size=n)
    lower = gen.uniform(0.0, 1.0, size=n - 1)
    upper = gen.uniform(0.0, 1.0, size=n - 1)
    if rho is not None:
        current = _tridiagonal_radius(main, lower, upper)
        if current == 0.0:
            raise InvalidValueError("the random draw has spectral radius 0 and cannot be rescaled; change rng.")
        scale = rho / current
        main, lower, upper = main * scale, lower * scale, upper * scale
    A = sp.diags_array([lower, main, upper], offsets=[-1, 0, 1], shape=(n, n), format="csr")
    return _assemble(A, sp.identity(n, format="csr"), sparse=sparse)
