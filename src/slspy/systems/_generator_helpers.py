"""The helpers shared by the plant generators (:mod:`slspy.systems.generators`): argument checks, assembly,
actuator and sensor placement."""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy._validation import as_choice, as_positive_float, as_real, check_memory
from slspy.exceptions import InvalidValueError
from slspy.systems.lti import LTISystem

la = lazy_module("scipy.linalg")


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
