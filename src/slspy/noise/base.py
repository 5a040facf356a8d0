"""The NoiseModel conceptual component."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from slspy._validation import as_count

__all__ = ["NoiseModel"]


class NoiseModel(ABC):
    """A disturbance process ``w`` (paper, Section III-A).

    Noise lives only in the simulation workflow: a synthesis algorithm never
    sees it, so a controller can be tested against noise it was not designed for.

    Declared dimension: ``n_w``, the length of ``w[t]``.

    What a subclass overrides: ``_generate(horizon)``, returning an array of
    shape ``(horizon, n_w)`` whose row ``t`` is ``w[t]``. The framework calls
    :meth:`generate` once at the start of each simulation; it validates the
    horizon and the returned block. Randomness comes only from an ``rng`` the
    model owns, restored on every call, so the same seed gives the same
    realization every time.
    """

    n_w: int

    def generate(self, horizon: int) -> np.ndarray:
        """Return ``w[0..horizon-1]`` as a read-only array of shape ``(horizon, n_w)``."""
        horizon = as_count(horizon, "horizon", minimum=0)
        block = np.array(self._generate(horizon), dtype=float)
        if block.shape != (horizon, self.n_w):
            from slspy.exceptions import DimensionError

            raise DimensionError(
                f"{type(self).__name__}._generate({horizon}) must return shape "
                f"({horizon}, {self.n_w}); got {block.shape}."
            )
        block.flags.writeable = False
        return block

    @abstractmethod
    def _generate(self, horizon: int) -> np.ndarray:
        """Return the block ``(horizon, n_w)`` (override this)."""

    def __add__(self, other: object):
        if not isinstance(other, NoiseModel):
            return NotImplemented
        from slspy.noise.models import SumNoise

        return SumNoise(self, other)
