"""The NoiseModel conceptual component."""

from __future__ import annotations

import numbers
from abc import ABC, abstractmethod

import numpy as np

from slspy import _validation
from slspy._validation import as_count, format_bytes
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, ResourceLimitError

__all__ = ["NoiseModel", "check_noise_block"]


def _entries(indices: np.ndarray, limit: int = 5) -> str:
    shown = ", ".join(str(int(i)) for i in indices[:limit])
    return shown + (f", ... ({len(indices)} in all)" if len(indices) > limit else "")


def _real_block(block: object, name: str, horizon: int, n_w: int) -> np.ndarray:
    """``block`` as a new float array; typed errors for complex, boolean, ragged or non-numeric samples."""
    try:
        raw = np.asarray(block)
        if raw.dtype.kind == "c":
            raise TypeError("complex samples; noise must be real")
        if raw.dtype.kind == "b":
            raise TypeError("boolean samples")
        if raw.dtype.kind == "O":
            odd = [v for v in raw.ravel() if isinstance(v, bool) or not isinstance(v, numbers.Real)]
            if odd:
                raise TypeError(f"an entry is {type(odd[0]).__name__}")
        elif raw.dtype.kind not in "fiu":
            raise TypeError(f"dtype {raw.dtype}")
        return np.array(raw, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(
            f"{name} produced noise samples that are not real numbers ({exc}); return a float array of "
            f"shape ({horizon}, {n_w})."
        ) from None


def _check_block_memory(model: object, horizon: int) -> None:
    """Refuse, before generating, a block that would not fit: ``2 * 8 * horizon * n_w`` bytes (block and copy)."""
    n_w = model.n_w
    if isinstance(n_w, (bool, np.bool_)) or not isinstance(n_w, numbers.Integral):
        raise InvalidTypeError(f"{type(model).__name__}.n_w must be a non-negative integer; got {n_w!r}.")
    if n_w < 0:
        raise InvalidValueError(f"{type(model).__name__}.n_w must be a non-negative integer; got {n_w!r}.")
    per_step = 2 * 8 * int(n_w)
    need = horizon * per_step
    if need == 0:
        return
    budget = _validation.available_memory()
    if need > budget:
        raise ResourceLimitError(
            f"{type(model).__name__}.generate({horizon}) needs {format_bytes(need)} ({need} bytes) for "
            f"{horizon} samples of length n_w={n_w}, but only {format_bytes(budget)} is available; "
            + (f"the longest horizon that fits is {int(budget // per_step)}." if budget >= per_step else
               "not even one sample fits: n_w is far too large.")
        )


def check_noise_block(model: object, block: object, horizon: int) -> np.ndarray:
    """Check a block of noise samples and return it as a read-only float array ``(horizon, n_w)``.

    The boundary check for everything a :class:`NoiseModel` hands to the
    simulation: the block must be real and numeric (no complex, boolean,
    string or object entries), of shape ``(horizon, model.n_w)``, and finite.
    A non-finite sample is reported with the first step ``t`` at which it
    occurs and the entries of ``w[t]`` that are bad, so a model that returns
    NaN at step 7 fails with "step 7" before any sample enters a state.
    A read-only float array (what :meth:`NoiseModel.generate` returns) is
    checked in place; anything else is copied.

    Raises
    ------
    InvalidTypeError
        Complex, boolean, non-numeric or ragged samples (also an InvalidValueError).
    InvalidValueError
        Non-finite samples.
    DimensionError
        A block of the wrong shape.
    """
    name = type(model).__name__
    n_w = model.n_w
    if isinstance(block, np.ndarray) and block.dtype == np.float64 and not block.flags.writeable:
        arr = block
    else:
        arr = _real_block(block, name, horizon, n_w)
    if arr.shape != (horizon, n_w):
        raise DimensionError(f"{name} must produce noise of shape ({horizon}, {n_w}) for {horizon} steps; "
                             f"got {arr.shape}.")
    finite = np.isfinite(arr)
    if not finite.all():
        step = int(np.flatnonzero(~finite.all(axis=1))[0])
        bad = np.flatnonzero(~finite[step])
        raise InvalidValueError(
            f"{name} produced a non-finite noise sample at step {step}: w[{step}] is NaN or infinite at "
            f"entries {_entries(bad)} (values {arr[step, bad[:5]].tolist()}); a NoiseModel must return finite "
            "samples."
        )
    arr.flags.writeable = False
    return arr


class NoiseModel(ABC):
    """A disturbance process ``w`` (paper, Section III-A).

    Noise lives only in the simulation workflow: a synthesis algorithm never
    sees it, so a controller can be tested against noise it was not designed for.

    Declared dimension: ``n_w``, the length of ``w[t]``.

    What a subclass overrides: ``_generate(horizon)``, returning an array of
    shape ``(horizon, n_w)`` whose row ``t`` is ``w[t]``. The framework calls
    :meth:`generate` once at the start of each simulation; it validates the
    horizon and the returned block (:func:`check_noise_block`: real, finite,
    of the declared shape; a bad sample is an :class:`~slspy.InvalidValueError`
    naming the model and the step). Randomness comes only from an ``rng`` the
    model owns, restored on every call, so the same seed gives the same
    realization every time.

    See Also
    --------
    slspy.noise.GaussianNoise : a built-in model.
    slspy.noise.ImpulseNoise : the paper's disturbance.
    slspy.testing.check_noise : checks that a subclass keeps the contract.
    slspy.simulation.Simulator : calls :meth:`generate` once per run.

    Examples
    --------
    A model of your own overrides ``_generate`` only:

    >>> import numpy as np
    >>> import slspy
    >>> class Ramp(slspy.NoiseModel):
    ...     def __init__(self):
    ...         self.n_w = 1
    ...     def _generate(self, horizon):
    ...         return np.arange(horizon, dtype=float)[:, None]
    >>> Ramp().generate(4).ravel().tolist()
    [0.0, 1.0, 2.0, 3.0]
    """

    n_w: int

    def generate(self, horizon: int) -> np.ndarray:
        """Return ``w[0..horizon-1]`` as a read-only array of shape ``(horizon, n_w)``.

        Raises
        ------
        ResourceLimitError
            When the block (and the checked copy of it) would not fit in the
            available memory; checked before anything is generated.
        InvalidValueError, DimensionError
            When the model returns bad samples (see :func:`check_noise_block`).
        """
        horizon = as_count(horizon, "horizon", minimum=0)
        _check_block_memory(self, horizon)
        return check_noise_block(self, self._generate(horizon), horizon)

    @abstractmethod
    def _generate(self, horizon: int) -> np.ndarray:
        """Return the block ``(horizon, n_w)`` (override this)."""

    def __add__(self, other: object):
        if not isinstance(other, NoiseModel):
            return NotImplemented
        return SumNoise(self, other)


class SumNoise(NoiseModel):
    """The sum of noise models of one dimension (also ``a + b``).

    See Also
    --------
    slspy.noise.ConcatenatedNoise : stacks models instead of adding them.

    Examples
    --------
    >>> import slspy
    >>> a = slspy.noise.FixedNoise([[1.0], [2.0]])
    >>> b = slspy.noise.ImpulseNoise(n_w=1, index=0, magnitude=5.0)
    >>> (a + b).generate(2).tolist()
    [[6.0], [2.0]]
    """

    def __init__(self, *models: NoiseModel) -> None:
        if not models or not all(isinstance(m, NoiseModel) for m in models):
            raise InvalidValueError("SumNoise needs one or more NoiseModel instances.")
        dims = {m.n_w for m in models}
        if len(dims) != 1:
            raise DimensionError(f"summed noise models must share n_w; got {[m.n_w for m in models]}.")
        self.models = tuple(models)
        self.n_w = dims.pop()

    def _generate(self, horizon: int) -> np.ndarray:
        return sum(m.generate(horizon) for m in self.models)
