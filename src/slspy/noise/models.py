"""Built-in noise models."""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy._validation import as_count, as_matrix, as_real, as_real_array, as_vector, check_memory
from slspy.exceptions import DimensionError, InvalidValueError
from slspy.noise.base import NoiseModel, SumNoise

__all__ = [
    "ZeroNoise",
    "GaussianNoise",
    "UniformNoise",
    "FixedNoise",
    "ImpulseNoise",
    "SumNoise",
    "ConcatenatedNoise",
    "concatenate",
]


def _rng_state(rng: Any) -> dict:
    """The bit-generator state that every ``generate`` call starts from."""
    if isinstance(rng, np.random.Generator):
        return rng.bit_generator.state
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)) or isinstance(
        rng, np.random.SeedSequence
    ):
        if isinstance(rng, (int, np.integer)) and rng < 0:
            raise InvalidValueError(f"rng must be a non-negative integer seed; got {rng}.")
        return np.random.default_rng(rng).bit_generator.state
    raise InvalidValueError(
        f"rng must be None, an integer seed, a SeedSequence or a numpy Generator; got {type(rng).__name__}."
    )


def _per_entry(value: Any, name: str, n_w: int) -> np.ndarray:
    """A scalar or a length-``n_w`` vector, as a float vector of length ``n_w``."""
    arr = as_real_array(value, name, what=f"a number or a vector of length {n_w}")
    check_memory(8.0 * n_w, f"{name} for n_w={n_w} disturbances", advice="Use a smaller n_w.")
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != n_w):
        raise DimensionError(f"{name} must be a scalar or a vector of length n_w={n_w}; got shape {arr.shape}.")
    return np.broadcast_to(arr, (n_w,)).copy()


def _generator(state: dict) -> np.random.Generator:
    gen = np.random.default_rng()
    gen.bit_generator.state = state
    return gen


class ZeroNoise(NoiseModel):
    """``w[t] = 0`` for all ``t``.

    See Also
    --------
    ImpulseNoise : one non-zero sample.

    Examples
    --------
    >>> import slspy
    >>> slspy.noise.ZeroNoise(2).generate(3).tolist()
    [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]
    """

    def __init__(self, n_w: int) -> None:
        self.n_w = as_count(n_w, "n_w")

    def _generate(self, horizon: int) -> np.ndarray:
        return np.zeros((horizon, self.n_w))


class GaussianNoise(NoiseModel):
    """Independent Gaussian samples ``w[t] ~ N(mean, covariance)``.

    Parameters
    ----------
    n_w : int, optional
        Dimension; inferred from ``mean`` or ``covariance`` when omitted.
    mean : float or array_like, default 0
    std : float or array_like, optional
        Standard deviation (scalar or per entry). Give ``std`` or ``covariance``
        (neither means unit variance).
    covariance : array_like, optional
        Symmetric positive semidefinite ``(n_w, n_w)`` covariance.
    rng : int, SeedSequence or numpy Generator, optional
        Seed; the same seed gives the same realization on every call.

    See Also
    --------
    UniformNoise : bounded samples.
    concatenate : stacks process and measurement noise.

    Examples
    --------
    The same seed gives the same realization; the sample covariance approaches ``covariance``:

    >>> import numpy as np
    >>> import slspy
    >>> noise = slspy.noise.GaussianNoise(covariance=[[4.0, 1.0], [1.0, 2.0]], rng=1)
    >>> w = noise.generate(20000)
    >>> w.shape, bool(np.array_equal(w, noise.generate(20000)))
    ((20000, 2), True)
    >>> bool(np.allclose(np.cov(w.T), [[4.0, 1.0], [1.0, 2.0]], atol=0.15))
    True
    """

    def __init__(
        self, n_w: int | None = None, *, mean: Any = 0.0, std: Any = None, covariance: Any = None, rng: Any = None
    ) -> None:
        if std is not None and covariance is not None:
            raise InvalidValueError("give std or covariance, not both.")
        if n_w is None:
            for cand, label in ((covariance, "covariance"), (std, "std"), (mean, "mean")):
                if cand is not None:
                    cand = as_real_array(cand, label)  # checked before its shape is read (ragged, text, complex)
                    if cand.ndim > 0:
                        n_w = cand.shape[0]
                        break
            else:
                raise InvalidValueError("n_w is needed when mean, std and covariance are all scalars.")
        self.n_w = as_count(n_w, "n_w")
        # the sampling factor is a dense n_w x n_w matrix
        check_memory(8.0 * self.n_w * self.n_w, f"a GaussianNoise with n_w={self.n_w} (its n_w x n_w factor)",
                     advice="Use a smaller n_w, or independent UniformNoise/a NoiseModel of your own for huge n_w.")
        self.mean = as_vector(_per_entry(mean, "mean", self.n_w), "mean", size=self.n_w)
        if covariance is not None:
            cov = np.array(as_matrix(covariance, "covariance", shape=(self.n_w, self.n_w)))
            if not np.allclose(cov, cov.T, atol=1e-12 * max(1.0, np.abs(cov).max())):
                raise InvalidValueError("covariance must be symmetric.")
            with np.errstate(all="ignore"):  # entries near the float range overflow: refused below, not warned
                vals, vecs = np.linalg.eigh((cov + cov.T) / 2)
            if not (np.all(np.isfinite(vals)) and np.all(np.isfinite(vecs))):
                raise InvalidValueError(
                    "covariance is too large to factor in floating point (its eigenvalues overflow); rescale the "
                    "noise (for example its units)."
                )
            if vals.min(initial=0.0) < -1e-10 * max(1.0, vals.max(initial=0.0)):
                raise InvalidValueError(
                    f"covariance must be positive semidefinite; its smallest eigenvalue is {vals.min():.3g}."
                )
            self._factor = vecs * np.sqrt(np.clip(vals, 0, None))
        else:
            s = 1.0 if std is None else std
            s = _per_entry(s, "std", self.n_w)
            if not np.all(np.isfinite(s)) or np.any(s < 0):
                raise InvalidValueError("std must be finite and non-negative.")
            self._factor = np.diag(s)
        self._state = _rng_state(rng)

    @property
    def covariance(self) -> np.ndarray:
        with np.errstate(over="ignore"):  # std above 1e154: the variance is inf in floats
            return self._factor @ self._factor.T

    def _generate(self, horizon: int) -> np.ndarray:
        e = _generator(self._state).standard_normal((horizon, self.n_w))
        with np.errstate(over="ignore", invalid="ignore"):  # a std near the float limit: refused by generate()
            return self.mean + e @ self._factor.T


class UniformNoise(NoiseModel):
    """Independent uniform samples, bounded: ``w[t]_i ~ U(low_i, high_i)``.

    ``bound=b`` is shorthand for ``low=-b, high=b``.

    See Also
    --------
    GaussianNoise : unbounded samples.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> w = slspy.noise.UniformNoise(3, bound=0.5, rng=0).generate(1000)
    >>> bool(np.all(np.abs(w) <= 0.5)), w.shape
    (True, (1000, 3))
    """

    def __init__(self, n_w: int, *, low: Any = None, high: Any = None, bound: Any = None, rng: Any = None) -> None:
        self.n_w = as_count(n_w, "n_w")
        if bound is not None:
            if low is not None or high is not None:
                raise InvalidValueError("give bound, or low and high, not both.")
            b = _per_entry(bound, "bound", self.n_w)
            low, high = -b, b
        low = _per_entry(-1.0 if low is None else low, "low", self.n_w)
        high = _per_entry(1.0 if high is None else high, "high", self.n_w)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))) or np.any(low > high):
            raise InvalidValueError("UniformNoise needs finite bounds with low <= high.")
        self.low, self.high = low, high
        self._state = _rng_state(rng)

    def _generate(self, horizon: int) -> np.ndarray:
        # low + (high - low) U[0, 1) is what Generator.uniform computes, draw for draw; written out because
        # uniform() refuses equal bounds of opposite zero sign (bound=-0.0) with an untyped ValueError
        with np.errstate(over="ignore"):
            width = self.high - self.low
        if not np.all(np.isfinite(width)):
            raise InvalidValueError(
                f"UniformNoise: high - low overflows float64 (low={self.low.tolist()}, high={self.high.tolist()}); "
                "use bounds whose difference is finite."
            )
        return self.low + width * _generator(self._state).random((horizon, self.n_w))


class FixedNoise(NoiseModel):
    """A given sequence: row ``t`` of ``w`` is ``w[t]``.

    A simulation longer than the sequence is an error (it is never padded).

    See Also
    --------
    ImpulseNoise : the paper's impulse without writing out the zeros.

    Examples
    --------
    >>> import slspy
    >>> slspy.noise.FixedNoise([[1.0], [2.0], [3.0]]).generate(2).tolist()
    [[1.0], [2.0]]
    """

    def __init__(self, w: Any) -> None:
        block = np.array(as_matrix(w, "w"))
        if np.ndim(w) == 1:
            block = block.reshape(-1, 1)
        self.n_w = block.shape[1]
        block.flags.writeable = False
        self.w = block

    def _generate(self, horizon: int) -> np.ndarray:
        if horizon > self.w.shape[0]:
            raise DimensionError(
                f"FixedNoise holds {self.w.shape[0]} samples but the simulation needs {horizon}; "
                "pass a longer sequence or a shorter horizon."
            )
        return self.w[:horizon]


class ImpulseNoise(NoiseModel):
    """An impulse: ``w[time] = magnitude * e_index``, zero elsewhere.

    The paper's setup is ``ImpulseNoise(n_w=10, index=5, magnitude=10)``
    (``index`` is zero-based).

    See Also
    --------
    FixedNoise : any given sequence.
    ZeroNoise : no disturbance at all.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> w = slspy.noise.ImpulseNoise(n_w=10, index=5, magnitude=10).generate(3)
    >>> bool(w[0, 5] == 10), float(np.abs(w).sum())
    (True, 10.0)
    """

    def __init__(self, *, n_w: int, index: int, magnitude: float = 1.0, time: int = 0) -> None:
        self.n_w = as_count(n_w, "n_w", minimum=1)
        self.index = as_count(index, "index")
        if self.index >= self.n_w:
            raise DimensionError(f"index must be in [0, {self.n_w - 1}]; got {self.index}.")
        self.time = as_count(time, "time")
        self.magnitude = as_real(magnitude, "magnitude", kind="a finite number")

    def _generate(self, horizon: int) -> np.ndarray:
        block = np.zeros((horizon, self.n_w))
        if self.time < horizon:
            block[self.time, self.index] = self.magnitude
        return block


class ConcatenatedNoise(NoiseModel):
    """Noise models stacked in dimension: ``w = [w_1; w_2; ...]``.

    The paper's LQG example stacks process noise and measurement noise this way.

    See Also
    --------
    concatenate : the function that builds one.
    SumNoise : adds models of one dimension.

    Examples
    --------
    >>> import slspy
    >>> w = slspy.noise.ConcatenatedNoise(slspy.noise.ZeroNoise(2), slspy.noise.FixedNoise([[7.0]])).generate(1)
    >>> w.tolist()
    [[0.0, 0.0, 7.0]]
    """

    def __init__(self, *models: NoiseModel) -> None:
        if not models or not all(isinstance(m, NoiseModel) for m in models):
            raise InvalidValueError("ConcatenatedNoise needs one or more NoiseModel instances.")
        self.models = tuple(models)
        self.n_w = sum(m.n_w for m in models)

    def _generate(self, horizon: int) -> np.ndarray:
        return np.hstack([m.generate(horizon) for m in self.models])


def concatenate(*models: NoiseModel) -> ConcatenatedNoise:
    """Stack noise models in dimension (see :class:`ConcatenatedNoise`).

    See Also
    --------
    ConcatenatedNoise : the model it returns.

    Examples
    --------
    Process noise on 3 states and measurement noise on 2 sensors, ``w = [w_x; w_y]``:

    >>> import slspy
    >>> process, measurement = slspy.noise.GaussianNoise(3, rng=0), slspy.noise.GaussianNoise(2, std=0.1, rng=1)
    >>> noise = slspy.noise.concatenate(process, measurement)
    >>> noise.n_w, noise.generate(5).shape
    (5, (5, 5))
    """
    return ConcatenatedNoise(*models)


