"""Plant generators: the paper's chain and other networked test plants."""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy._validation import as_choice, as_count, as_flag, as_positive_float, as_real, check_memory
from slspy.exceptions import InvalidValueError
from slspy.systems.lti import LTISystem

la = lazy_module("scipy.linalg")

__all__ = ["chain", "doubly_stochastic_chain", "random_chain", "grid_2d", "power_grid"]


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


def _check_size(n_states: int, *, sparse: bool, what: str) -> None:
    """Refuse, before allocating, a fully actuated plant of ``n_states`` states that would not fit in memory.

    Dense: ``A, B1, B2`` and the ``2n x n`` blocks ``C1, D12`` (``7 n^2`` floats);
    sparse: a few dozen floats per state.
    """
    per = 7.0 * n_states * n_states if not sparse else 40.0 * n_states
    check_memory(8.0 * per, f"{what} with {n_states} states ({'sparse' if sparse else 'dense'})",
                 advice="Use sparse=True for large networks, or fewer nodes.")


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


# -- helpers shared by the generators below -----------------------------------------


def _as_rng(rng: Any) -> np.random.Generator:
    """A numpy Generator from ``None``, an integer seed, a SeedSequence or a Generator."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, np.random.SeedSequence) or (
        isinstance(rng, numbers.Integral) and not isinstance(rng, bool)
    ):
        if isinstance(rng, numbers.Integral) and rng < 0:
            raise InvalidValueError(f"rng must be a non-negative integer seed; got {rng}.")
        return np.random.default_rng(rng)
    raise InvalidValueError(
        f"rng must be None, an integer seed, a SeedSequence or a numpy Generator; got {type(rng).__name__}."
    )


def _as_range(value: Any, name: str) -> tuple[float, float]:
    """A ``(low, high)`` pair with ``0 < low <= high`` (a scalar means ``(v, v)``)."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        value = (value, value)
    try:
        low, high = value
    except (TypeError, ValueError):
        raise InvalidValueError(f"{name} must be a positive number or a pair (low, high); got {value!r}.") from None
    low = as_positive_float(low, f"{name}[0]")
    high = as_positive_float(high, f"{name}[1]")
    if low > high:
        raise InvalidValueError(f"{name} must satisfy low <= high; got ({low}, {high}).")
    return low, high


def _assemble(A: sp.csr_array, B2: sp.csr_array, *, sparse: bool) -> LTISystem:
    """``B1 = I``, ``C1 = [I; 0]``, ``D12 = [0; I]`` around sparse ``A`` and ``B2``.

    Everything is built sparse; the dense path converts at the very end.
    """
    n, m = B2.shape
    eye_n = sp.identity(n, format="csr")
    C1 = sp.vstack([eye_n, sp.csr_array((m, n))], format="csr")
    D12 = sp.vstack([sp.csr_array((n, m)), sp.identity(m, format="csr")], format="csr")
    mats = dict(A=sp.csr_array(A), B1=eye_n, B2=sp.csr_array(B2), C1=C1, D12=D12)
    if not sparse:
        mats = {k: v.toarray() for k, v in mats.items()}
    return LTISystem(**mats)


def _tridiagonal_radius(diagonal: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """Spectral radius of a tridiagonal matrix whose off-diagonal products are >= 0.

    Such a matrix is similar to the symmetric tridiagonal matrix with off-diagonal
    ``sqrt(lower * upper)``, so its eigenvalues are real and the two extreme ones
    come from LAPACK's bisection in O(n) memory (no dense matrix).
    """
    n = diagonal.shape[0]
    if n == 1:
        return float(abs(diagonal[0]))
    off = np.sqrt(lower * upper)
    lo = la.eigvalsh_tridiagonal(diagonal, off, select="i", select_range=(0, 0))[0]
    hi = la.eigvalsh_tridiagonal(diagonal, off, select="i", select_range=(n - 1, n - 1))[0]
    return float(max(abs(lo), abs(hi)))


def _actuator_matrix(n: int, nodes: np.ndarray, gains: np.ndarray | float = 1.0) -> sp.csr_array:
    """``B2`` with column ``j`` equal to ``gains[j] * e_{nodes[j]}``."""
    m = nodes.shape[0]
    data = np.broadcast_to(np.asarray(gains, dtype=float), (m,)).copy()
    return sp.csr_array((data, (nodes, np.arange(m))), shape=(n, m))


def _nodes(n: int, density: float, placement: str, gen: np.random.Generator | None) -> np.ndarray:
    """``max(1, round(density * n))`` sorted nodes: evenly spread (``"even"``) or drawn by ``gen``."""
    k = max(1, int(round(density * n)))
    if k >= n:
        return np.arange(n)
    if placement == "even":
        return np.round(np.linspace(0, n - 1, k)).astype(np.int64)  # spacing >= 1: distinct after rounding
    return np.sort(gen.choice(n, size=k, replace=False))


def _density(value: Any, name: str) -> float:
    density = as_real(value, name)
    if not 0.0 < density <= 1.0:
        raise InvalidValueError(f"{name} must be in (0, 1] (the fraction of nodes that carry one); got {density}.")
    return density


class _Partial:
    """Partial actuation and sensing of a generator: which nodes, and the noise levels (validated once)."""

    def __init__(self, actuators: np.ndarray | None, sensors: np.ndarray | None, process_noise: float,
                 measurement_noise: float, default: bool) -> None:
        self.actuators, self.sensors = actuators, sensors
        self.process_noise, self.measurement_noise = process_noise, measurement_noise
        self.default = default

    @classmethod
    def parse(cls, n: int, *, actuator_density: Any, sensor_density: Any, placement: Any, rng: Any,
              process_noise: Any, measurement_noise: Any) -> _Partial:
        act = _density(actuator_density, "actuator_density")
        sens = None if sensor_density is None else _density(sensor_density, "sensor_density")
        placement = as_choice(placement, "placement", ("even", "random"))
        w = as_positive_float(process_noise, "process_noise", allow_zero=True)
        if measurement_noise is not None and sens is None:
            raise InvalidValueError(
                "measurement_noise applies to a plant with sensors: pass sensor_density (or drop measurement_noise)."
            )
        sigma = 1.0 if measurement_noise is None else as_positive_float(measurement_noise, "measurement_noise",
                                                                       allow_zero=True)
        gen = _as_rng(rng) if placement == "random" else None
        if rng is not None and placement == "even":
            _as_rng(rng)  # validated all the same
        actuators = None if act == 1.0 else _nodes(n, act, placement, gen)
        sensors = None if sens is None else _nodes(n, sens, placement, gen)
        default = actuators is None and sensors is None and w == 1.0
        return cls(actuators, sensors, w, sigma, default)

    def assemble(self, A: sp.csr_array, *, sparse: bool, B2: sp.csr_array | None = None) -> LTISystem:
        """The plant around ``A``: ``B2`` on the actuated nodes (or as given), sensors and noise as parsed."""
        n = A.shape[0]
        if B2 is None:
            nodes = np.arange(n) if self.actuators is None else self.actuators
            B2 = _actuator_matrix(n, nodes)
        return _output_feedback_plant(A, B2, sensors=self.sensors, process_noise=self.process_noise,
                                     measurement_noise=self.measurement_noise, sparse=sparse)


def _output_feedback_plant(A: Any, B2: Any, *, sensors: np.ndarray | None, process_noise: float = 1.0,
                          measurement_noise: float = 1.0, sparse: bool = False) -> LTISystem:
    """``C1 = [I; 0]``, ``D12 = [0; I]`` around ``A, B2``; with ``sensors``, ``C2`` selects those states.

    State feedback (``sensors=None``): ``B1 = process_noise I``. Output
    feedback: ``C2`` has the row ``e_i'`` per sensed state ``i``,
    ``B1 = [process_noise I, 0]``, ``D21 = [0, measurement_noise I]`` and
    ``D22 = 0`` (``w`` stacks the process and the sensor noise).
    """
    A, B2 = sp.csr_array(A), sp.csr_array(B2)
    n, m = B2.shape
    eye_n = sp.identity(n, format="csr")
    C1 = sp.vstack([eye_n, sp.csr_array((m, n))], format="csr")
    D12 = sp.vstack([sp.csr_array((n, m)), sp.identity(m, format="csr")], format="csr")
    mats: dict[str, Any] = dict(A=A, B2=B2, C1=C1, D12=D12)
    if sensors is None:
        mats["B1"] = sp.csr_array(process_noise * eye_n)
    else:
        p = sensors.shape[0]
        mats["C2"] = sp.csr_array((np.ones(p), (np.arange(p), sensors)), shape=(p, n))
        mats["B1"] = sp.hstack([process_noise * eye_n, sp.csr_array((n, p))], format="csr")
        mats["D21"] = sp.hstack([sp.csr_array((p, n)), measurement_noise * sp.identity(p, format="csr")],
                                format="csr")
        mats["D22"] = sp.csr_array((p, m))
    if not sparse:
        mats = {k: v.toarray() for k, v in mats.items()}
    return LTISystem(**mats, state_feedback=sensors is None)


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
