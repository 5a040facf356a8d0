r"""The neutral FIR layer: finite impulse response maps, their products and norms.

An FIR map of horizon ``T`` is a matrix polynomial in the delay ``z^{-1}``,

.. math::

    G(z) = \sum_{\tau=0}^{T} G[\tau]\, z^{-\tau},

stored as its coefficients: an array of shape ``(taps, rows, cols)`` with
``taps = T + 1`` and ``G[tau]`` the coefficient of ``z^-tau`` (so ``G[0]`` is the
feed-through), or a :class:`SparseFIRMap` (one ``scipy.sparse`` matrix per
coefficient) for large localized maps. In the time domain the map is the
convolution ``y[t] = sum_tau G[tau] u[t - tau]``.

This package sits below systems, controllers and synthesis: it imports only
numpy, scipy, :mod:`warnings`, :mod:`slspy.exceptions` and :mod:`slspy._validation`, so every
layer above can share it. Its modules: :mod:`slspy.fir.maps` (the map type,
products, stacking, Markov parameters), :mod:`slspy.fir.norms` (H2 and l1)
and :mod:`slspy.fir.hinf` (the H-infinity norm and its certificate).
"""

from slspy.fir.hinf import FIR_PENCIL_STATES as FIR_PENCIL_STATES
from slspy.fir.hinf import _circle_crossings as _circle_crossings
from slspy.fir.hinf import _two_step as _two_step
from slspy.fir.hinf import fir_hinf_norm
from slspy.fir.maps import (
    SparseFIRMap,
    as_fir,
    fir_array,
    fir_product,
    markov_parameters,
    stack_taps,
)
from slspy.fir.maps import impulse_coefficients as impulse_coefficients
from slspy.fir.norms import _vector_norms as _vector_norms  # used by slspy.analysis
from slspy.fir.norms import fir_h2_norm, fir_l1_norm

__all__ = [
    "fir_array",
    "SparseFIRMap",
    "as_fir",
    "fir_product",
    "stack_taps",
    "markov_parameters",
    "fir_h2_norm",
    "fir_hinf_norm",
    "fir_l1_norm",
]
