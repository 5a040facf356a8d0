r"""The decision variable of an IOP problem and the exact FIR products built from it.

The IOP achievability constraints

.. math::

    \begin{bmatrix} I & -G \end{bmatrix}
    \begin{bmatrix} X & W \\ Y & Z \end{bmatrix} = \begin{bmatrix} I & 0 \end{bmatrix},
    \qquad
    \begin{bmatrix} X & W \\ Y & Z \end{bmatrix}
    \begin{bmatrix} -G \\ I \end{bmatrix} = \begin{bmatrix} 0 \\ I \end{bmatrix}

have the solution set ``X = I + G Y``, ``W = G + G Y G``, ``Z = I + Y G``
parametrized by ``Y``. ``Y`` is the only decision variable: an FIR map of
horizon ``T`` (coefficients ``tau = 0..T``), stored on its support exactly as
SLS stores its maps (:class:`~slspy.synthesis.core.variables.FIRVariables`, one cvxpy
vector ``v``, ``vec(Y) = S v`` in C order over ``(tau, row, col)``).
``X``, ``W`` and ``Z`` are the *exact* FIR products with the plant's
coefficients, so they are longer than ``T + 1``: with ``L`` taps of ``G``,
``X`` and ``Z`` have ``T + L`` coefficients and ``W`` has ``T + 2L - 1``. The
achievability equations then hold exactly, for every ``v``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy.exceptions import DimensionError, InvalidValueError
from slspy.fir import fir_array as _fir
from slspy.fir import fir_product
from slspy.synthesis.core.achievability import (
    Equation,
    Term,
    VariableLayout,
    build_equations,
    iop_image_equations,
)
from slspy.synthesis.core.variables import FIRVariables

sfft = lazy_module("scipy.fft")

__all__ = ["IOPVariables", "MAP_NAMES", "fir_product"]

MAP_NAMES = ("X", "W", "Y", "Z")


class IOPVariables(FIRVariables):
    """The decision variable ``Y`` of an IOP problem, handed to every module.

    ``phi["Y"]`` is the :class:`~slspy.synthesis.sls.maps.FIRMapVariable` of
    ``Y`` (shape ``(T+1, n_inputs, n_outputs)``); :attr:`system` is the
    :class:`~slspy.LTIFIRSystem`. Modules reach the other maps as affine
    functions of ``v``:

    - :meth:`affine` ``(name)`` -> ``(M, c, shape)`` with ``vec(name) = M v + c``
      for ``name`` in ``"X", "W", "Y", "Z"`` (sparse ``M``, exact products);
    - :meth:`product` ``(left, right)`` -> sparse ``M`` with
      ``M v = vec(left * Y * right)`` for FIR arrays ``left``/``right``;
    - :meth:`gram` ``(left, right, constant)`` -> ``(H, g, c0)`` with
      ``||constant + left * Y * right||^2 = v'Hv + 2 g'v + c0``, computed
      with FFTs (no product operator is formed), for quadratic objectives.

    See Also
    --------
    slspy.iop.compose_gram : composes objectives on it.
    slspy.sls.SLSVariables : the SLS counterpart.

    Examples
    --------
    ``X = I + G Y``, so at ``Y = 0`` the constant part of ``X`` is the identity at ``k = 0``:

    >>> import numpy as np
    >>> import slspy
    >>> plant = slspy.LTIFIRSystem.from_lti(slspy.systems.chain(3), taps=30)
    >>> phi = slspy.iop.IOPVariables(plant, 2, np.ones((3, 3, 3), dtype=bool))
    >>> phi.map_shape("Y"), phi.map_shape("X")
    ((3, 3, 3), (32, 3, 3))
    >>> M, c, shape = phi.affine("X")
    >>> M.shape, c[:5].tolist()
    ((288, 27), [1.0, 0.0, 0.0, 0.0, 1.0])
    """

    parametrization = "iop"

    def __init__(self, system: Any, horizon: int, mask: np.ndarray) -> None:
        super().__init__(system, horizon, {"Y": mask})

    @property
    def state_feedback(self) -> bool:
        return False

    def zero_quadratic(self):
        from slspy.synthesis.core.quadratic import GramForm

        return GramForm.zero(self.n_variables)

    # -- shapes ------------------------------------------------------------------
    def map_shape(self, name: str) -> tuple[int, int, int]:
        """The shape ``(taps, rows, cols)`` of map ``name`` (X, W, Y, Z)."""
        s, T = self.system, self.horizon
        L = s.G.shape[0]
        m, p = s.n_inputs, s.n_outputs
        shapes = {"X": (T + L, p, p), "W": (T + 2 * L - 1, p, m), "Y": (T + 1, m, p), "Z": (T + L, m, m)}
        if name not in shapes:
            raise InvalidValueError(f"no IOP map {name!r}; the maps are {MAP_NAMES}.")
        return shapes[name]

    def _entries(self):
        fmap = self["Y"]
        return np.unravel_index(fmap._flat, fmap.shape), fmap.shape

    # -- affine images -----------------------------------------------------------
    def product(self, left: Any = None, right: Any = None) -> sp.csr_array:
        """Sparse ``M`` with ``M v = vec(left * Y * right)`` (full product length, C order).

        Built by the achievability kernel
        (:func:`~slspy.synthesis.core.achievability.build_equations`): one term
        ``left[k] Y[tau - k - l] right[l]`` per pair of coefficients.
        """
        fmap = self["Y"]
        taps, m, p = fmap.shape
        L = None if left is None else _fir(left, "left")
        R = None if right is None else _fir(right, "right")
        if L is not None and L.shape[2] != m:
            raise DimensionError(f"cannot multiply: the left factor is {L.shape[1]}x{L.shape[2]}, the map has {m} "
                                 "rows.")
        if R is not None and R.shape[1] != p:
            raise DimensionError(f"cannot multiply: the map has {p} columns, the right factor is "
                                 f"{R.shape[1]}x{R.shape[2]}.")
        lefts = [(0, None)] if L is None else [(k, L[k]) for k in range(L.shape[0]) if np.any(L[k])]
        rights = [(0, None)] if R is None else [(k, R[k]) for k in range(R.shape[0]) if np.any(R[k])]
        out_taps = taps + (0 if L is None else L.shape[0] - 1) + (0 if R is None else R.shape[0] - 1)
        shape = (m if L is None else L.shape[1], p if R is None else R.shape[2])
        terms = tuple(Term("Y", left=a, right=b, shift=-(k + k2)) for k, a in lefts for k2, b in rights)
        eq = Equation("product", shape, out_taps, terms)
        return build_equations(VariableLayout.from_variables(self), [eq]).E

    def affine(self, name: str) -> tuple[sp.csr_array, np.ndarray, tuple[int, int, int]]:
        """``(M, c, shape)`` with ``vec(map) = M v + c`` for ``name`` in X, W, Y, Z.

        ``X = I + G Y``, ``W = G + G Y G``, ``Z = I + Y G``
        (:func:`~slspy.synthesis.core.achievability.iop_image_equations`); ``W`` is the
        costliest (its operator has about ``len(G)^2`` more entries than ``Y``).
        """
        shape = self.map_shape(name)
        if name == "Y":
            return self["Y"].selector(), np.zeros(int(np.prod(shape))), shape
        eqs = build_equations(VariableLayout.from_variables(self), [iop_image_equations(self.system.G, self.horizon,
                                                                                         name)])
        return eqs.E, eqs.e, shape

    # -- quadratic forms -----------------------------------------------------------
    def gram(self, left: Any, right: Any, constant: Any = None) -> tuple[np.ndarray, np.ndarray, float]:
        r"""``(H, g, c0)`` with ``||C + L * Y * R||^2 = v'Hv + 2 g'v + c0`` (sum over all coefficients).

        Computed exactly by Parseval on ``N`` frequencies, ``N`` longer than
        every sequence involved: with ``vec`` in C order,
        ``vec(L Y R) = (L kron R') vec(Y)`` at each frequency, so ``H`` is block
        Toeplitz in ``tau - tau'`` with blocks the inverse DFT of
        ``(L^H L) kron (conj(R) R')``, and ``g`` is the inverse DFT of
        ``vec(L^H C R^H)``. Cost: ``O(N (mp)^2)`` plus gathering ``H`` on the support.
        """
        L = _fir(left, "left")
        R = _fir(right, "right")
        entries, shape = self._entries()
        T1, m, p = shape
        if L.shape[2] != m or R.shape[1] != p:
            raise DimensionError(
                f"cannot form L * Y * R: Y[tau] is {m}x{p}, L[k] is {L.shape[1:]}, R[k] is {R.shape[1:]}."
            )
        rows, cols = L.shape[1], R.shape[2]
        C = np.zeros((1, rows, cols)) if constant is None else _fir(constant, "constant")
        if C.shape[1:] != (rows, cols):
            raise DimensionError(f"the constant must be {rows}x{cols} per coefficient; got {C.shape[1:]}.")
        N = sfft.next_fast_len(max(T1 + L.shape[0] + R.shape[0], C.shape[0]) + 1)
        Lf = sfft.fft(L, n=N, axis=0)
        Rf = sfft.fft(R, n=N, axis=0)
        LL = np.einsum("wri,wrk->wik", Lf.conj(), Lf)  # L^H L
        RR = np.einsum("wjc,wlc->wjl", Rf.conj(), Rf)  # conj(R) R^T
        Gw = np.einsum("wik,wjl->wijkl", LL, RR).reshape(N, m * p, m * p)
        Hblk = sfft.ifft(Gw, axis=0).real
        tau, i, j = entries
        ab = i * p + j
        H = Hblk[(tau[:, None] - tau[None, :]) % N, ab[:, None], ab[None, :]]
        H = (H + H.T) / 2
        if constant is None:
            return H, np.zeros(tau.size), 0.0
        Cf = sfft.fft(C, n=N, axis=0)
        Q = np.einsum("wri,wrc,wjc->wij", Lf.conj(), Cf, Rf.conj())  # L^H C R^H
        gseq = sfft.ifft(Q.reshape(N, m * p), axis=0).real
        g = gseq[tau, ab]
        return H, g, float(np.sum(C**2))

    def value(self, name: str) -> np.ndarray:
        """The solved map ``name`` (X, W, Y or Z) as an array ``(taps, rows, cols)``."""
        if name not in MAP_NAMES:
            return super().value(name)
        Y = super().value("Y")
        if name == "Y":
            return Y
        G = self.system.G
        shape = self.map_shape(name)
        if name == "X":
            out = fir_product(G, Y)
        elif name == "Z":
            out = fir_product(Y, G)
        else:
            out = fir_product(G, Y, G)
            out[: G.shape[0]] += G
            return out
        out[0] += np.eye(shape[1])
        return out
