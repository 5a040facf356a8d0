"""Networked test plants on graphs: the 2-D grid and the power grid (public as :mod:`slspy.systems.generators`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy._validation import as_choice, as_count, as_flag, as_positive_float, as_real
from slspy.exceptions import InvalidValueError
from slspy.systems._generator_helpers import (
    _actuator_matrix,
    _as_range,
    _as_rng,
    _assemble,
    _check_size,
    _output_feedback_plant,
    _Partial,
)
from slspy.systems.lti import LTISystem

la = lazy_module("scipy.linalg")

__all__ = ["grid_2d", "power_grid"]


def _path_adjacency(n: int) -> sp.csr_array:
    ones = np.ones(n - 1)
    return sp.diags_array([ones, ones], offsets=[-1, 1], shape=(n, n), format="csr")


def grid_2d(
    rows: int,
    cols: int,
    *,
    diagonal: float = 0.3,
    coupling: float = 0.1,
    spectral_radius: float | None = None,
    sparse: bool = False,
    actuator_density: float = 1.0,
    sensor_density: float | None = None,
    placement: str = "even",
    rng: Any = None,
    process_noise: float = 1.0,
    measurement_noise: float | None = None,
) -> LTISystem:
    r"""A nearest-neighbour 2-D grid of ``rows x cols`` nodes, fully actuated by default.

    Node ``(i, j)`` is state ``i * cols + j`` (row-major). ``A = d I + c G`` with
    ``G`` the grid's adjacency matrix (four neighbours inside, fewer on the
    border), so the eigenvalues are, in closed form,

    .. math::

        d + 2c\left(\cos\frac{\pi k}{\text{rows}+1} + \cos\frac{\pi l}{\text{cols}+1}\right),
        \quad 1 \le k \le \text{rows},\ 1 \le l \le \text{cols}.

    Parameters
    ----------
    rows, cols : int
        Grid size, each at least 1.
    diagonal, coupling : float, default 0.3 and 0.1
        ``d`` and ``c`` above.
    spectral_radius : float, optional
        If given, ``A`` is rescaled (using the closed form) to this spectral radius.
    sparse : bool, default False
        Build scipy.sparse matrices.
    actuator_density, sensor_density, placement, rng, process_noise, measurement_noise
        Partial actuation and sensing, as in :func:`chain` (nodes in row-major
        order).

    Returns
    -------
    LTISystem
        With the defaults ``B1 = B2 = I``, ``C1 = [I; 0]``, ``D12 = [0; I]``,
        state feedback.

    See Also
    --------
    slspy.systems.chain : the one-dimensional chain.
    power_grid : a random mesh with second-order nodes.

    Examples
    --------
    The largest eigenvalue is the closed form with ``k = l = 1``:

    >>> import numpy as np
    >>> import slspy
    >>> plant = slspy.systems.grid_2d(3, 4, diagonal=0.3, coupling=0.1)
    >>> expected = 0.3 + 2 * 0.1 * (np.cos(np.pi / 4) + np.cos(np.pi / 5))
    >>> plant.n_states, bool(np.isclose(max(np.linalg.eigvalsh(plant.A)), expected))
    (12, True)
    """
    rows = as_count(rows, "rows", minimum=1)
    cols = as_count(cols, "cols", minimum=1)
    d = as_real(diagonal, "diagonal")
    c = as_real(coupling, "coupling")
    rho = None if spectral_radius is None else as_positive_float(spectral_radius, "spectral_radius")
    sparse = as_flag(sparse, "sparse")
    partial = _Partial.parse(rows * cols, actuator_density=actuator_density, sensor_density=sensor_density,
                             placement=placement, rng=rng, process_noise=process_noise,
                             measurement_noise=measurement_noise)
    _check_size(rows * cols, sparse=sparse, what="grid_2d")
    adjacency = sp.kron(_path_adjacency(rows), sp.identity(cols), format="csr") + sp.kron(
        sp.identity(rows), _path_adjacency(cols), format="csr"
    )
    n = rows * cols
    scale = 1.0
    if rho is not None:
        lam_r = 2.0 * np.cos(np.pi / (rows + 1)) if rows > 1 else 0.0
        lam_c = 2.0 * np.cos(np.pi / (cols + 1)) if cols > 1 else 0.0
        # the grid spectrum is symmetric about d, so the extremes are d +- |c| (lam_r + lam_c)
        current = abs(d) + abs(c) * (lam_r + lam_c)
        if current == 0.0:
            raise InvalidValueError("A = 0 (diagonal = coupling = 0) cannot be rescaled to a spectral radius.")
        scale = rho / current
    A = sp.csr_array(scale * (d * sp.identity(n, format="csr") + c * adjacency))
    if not partial.default:
        return partial.assemble(A, sparse=sparse)
    return _assemble(A, sp.identity(n, format="csr"), sparse=sparse)


def _mesh_edges(n: int, gen: np.random.Generator, edge_probability: float) -> tuple[np.ndarray, np.ndarray]:
    """Edges of a random connected mesh on ``n`` buses laid out row-major on a near-square grid.

    Every bus but the first is joined to its left or its upper grid neighbour
    (chosen at random; forced on the first row and column), which is a spanning
    tree; every other grid edge is added with probability ``edge_probability``.
    """
    cols = int(np.ceil(np.sqrt(n)))
    k = np.arange(1, n)
    row, col = k // cols, k % cols
    has_left, has_up = col > 0, row > 0
    pick_left = np.where(has_left & has_up, gen.random(n - 1) < 0.5, has_left)
    parent = np.where(pick_left, k - 1, k - cols)
    # the grid edge not used by the tree, where it exists
    other = np.where(pick_left, k - cols, k - 1)
    other_exists = has_left & has_up
    extra = other_exists & (gen.random(n - 1) < edge_probability)
    src = np.concatenate([k, k[extra]])
    dst = np.concatenate([parent, other[extra]])
    return src, dst


def power_grid(
    n_buses: int,
    *,
    rng: Any,
    sparse: bool = False,
    dt: float = 0.2,
    edge_probability: float = 0.5,
    inertia: Any = (1.0, 2.0),
    damping: Any = (0.5, 1.0),
    susceptance: Any = (0.5, 1.0),
    sensors: str | None = None,
    process_noise: float = 1.0,
    measurement_noise: float | None = None,
) -> LTISystem:
    r"""A random power network: the linearized swing equation on a connected mesh.

    Each bus ``i`` has a phase angle ``theta_i`` and a frequency ``omega_i``,

    .. math::

        \dot\theta_i = \omega_i, \qquad
        m_i \dot\omega_i = -d_i \omega_i - \sum_{j \sim i} k_{ij} (\theta_i - \theta_j) + u_i + w_i^\omega,

    discretized with forward Euler at step ``dt`` (which keeps ``A`` as sparse as
    the network): ``theta+ = theta + dt omega`` and
    ``omega+ = omega + (dt / m) (-d omega - L theta + u)``, where ``L`` is the
    weighted graph Laplacian. The state is interleaved per bus,
    ``x = [theta_1, omega_1, theta_2, omega_2, ...]`` (``2 n_buses`` states).

    The topology: buses sit row-major on a near-square grid; a random spanning
    tree of grid edges keeps the network connected and each remaining grid edge
    is added with probability ``edge_probability``. Inertias ``m_i``, dampings
    ``d_i`` and line susceptances ``k_ij`` are drawn uniformly from the given
    ``(low, high)`` ranges.

    Parameters
    ----------
    n_buses : int
        Number of buses, at least 1.
    rng : None, int, SeedSequence or numpy Generator
        Source of the topology and the parameters (required).
    sparse : bool, default False
        Build scipy.sparse matrices.
    dt : float, default 0.2
        Discretization step, > 0.
    edge_probability : float, default 0.5
        Probability in ``[0, 1]`` of each non-tree grid edge.
    inertia, damping, susceptance : float or (low, high)
        Positive ranges of ``m_i``, ``d_i`` and ``k_ij``.
    sensors : {None, "phase", "frequency", "all"}, optional
        ``None`` (the default): state feedback. Otherwise an output-feedback
        plant that measures the phase angles ``theta_i`` (``"phase"``, the
        PMU-like case: observable, since ``omega`` follows from two
        consecutive angles), the frequencies (``"frequency"``: the common
        angle mode, eigenvalue 1, is then unobservable, so no FIR
        controller exists; kept for diagnosis examples) or every state
        (``"all"``); ``C2`` selects those states (one row per bus, in bus
        order), ``B1 = [process_noise I, 0]``, ``D21 = [0, measurement_noise I]``,
        ``D22 = 0``.
    process_noise : float, default 1.0
        ``>= 0``, the scale of the process noise: ``B1 = process_noise I``
        (state feedback) or its first block.
    measurement_noise : float, optional
        ``>= 0``, the sensor noise level (default 1.0); only with ``sensors``.

    Returns
    -------
    LTISystem
        ``2 n_buses`` states; ``B2`` (``2 n_buses x n_buses``) actuates the
        frequency states with ``dt / m_i``; ``C1 = [I; 0]``, ``D12 = [0; I]``;
        with the defaults ``B1 = I`` and state feedback.

    See Also
    --------
    grid_2d : a deterministic grid of first-order nodes.
    slspy.systems.chain : the paper's chain.

    Examples
    --------
    >>> import slspy
    >>> grid = slspy.systems.power_grid(9, rng=0, sensors="phase", measurement_noise=0.1)
    >>> grid.n_states, grid.n_outputs, grid.state_feedback
    (18, 9, False)
    """
    n = as_count(n_buses, "n_buses", minimum=1)
    gen = _as_rng(rng)
    sparse = as_flag(sparse, "sparse")
    # the mesh's edges are drawn per bus pair up to a few neighbours: bounded by the sparse size too
    _check_size(2 * n, sparse=sparse, what="power_grid")
    dt = as_positive_float(dt, "dt")
    p = as_real(edge_probability, "edge_probability")
    if not 0.0 <= p <= 1.0:
        raise InvalidValueError(f"edge_probability must be in [0, 1]; got {p}.")
    m_rng, d_rng, k_rng = _as_range(inertia, "inertia"), _as_range(damping, "damping"), _as_range(
        susceptance, "susceptance"
    )
    if sensors is not None:
        sensors = as_choice(sensors, "sensors", ("phase", "frequency", "all"))
    w = as_positive_float(process_noise, "process_noise", allow_zero=True)
    if measurement_noise is not None and sensors is None:
        raise InvalidValueError("measurement_noise applies to a plant with sensors: pass sensors='phase' (or "
                                "'frequency', 'all'), or drop measurement_noise.")
    sigma = 1.0 if measurement_noise is None else as_positive_float(measurement_noise, "measurement_noise",
                                                                   allow_zero=True)
    src, dst = _mesh_edges(n, gen, p)
    m = gen.uniform(*m_rng, size=n)
    d = gen.uniform(*d_rng, size=n)
    k = gen.uniform(*k_rng, size=src.shape[0])
    ends = (np.concatenate([src, dst]), np.concatenate([dst, src]))
    weights = sp.csr_array((np.concatenate([k, k]), ends), shape=(n, n))
    laplacian = sp.diags_array(np.asarray(weights.sum(axis=1)).ravel(), format="csr") - weights
    lap = laplacian.tocoo()
    theta = 2 * np.arange(n)
    omega = theta + 1
    # block rows: theta+ = theta + dt omega ; omega+ = omega (1 - dt d / m) - (dt / m) L theta
    r = np.concatenate([theta, theta, omega, omega[lap.row]])
    c = np.concatenate([theta, omega, omega, theta[lap.col]])
    v = np.concatenate([np.ones(n), np.full(n, dt), 1.0 - dt * d / m, -dt * lap.data / m[lap.row]])
    A = sp.csr_array((v, (r, c)), shape=(2 * n, 2 * n))
    A.sum_duplicates()
    B2 = _actuator_matrix(2 * n, omega, dt / m)
    if sensors is None and w == 1.0:
        return _assemble(A, B2, sparse=sparse)
    measured = None if sensors is None else {"phase": theta, "frequency": omega, "all": np.arange(2 * n)}[sensors]
    return _output_feedback_plant(A, B2, sensors=measured, process_noise=w, measurement_noise=sigma, sparse=sparse)
