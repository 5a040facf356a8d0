r"""The Input-Output Parametrization (IOP) as a SynthesisAlgorithm."""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp

from slspy.controllers.iop import IOPController
from slspy.exceptions import InfeasibleError, InvalidValueError, NotSupportedError, StabilityWarning
from slspy.synthesis.iop.modules import GramForm, compose_gram, masked_equalities
from slspy.synthesis.iop.variables import MAP_NAMES, IOPVariables, fir_product
from slspy.synthesis.result import SynthesisResult
from slspy.synthesis.sls.algorithm import SLS
from slspy.synthesis.sls.direct import solve_dense_equality_qp
from slspy.synthesis.sls.modules import SLSConstraint, SLSObjective, Weighted
from slspy.synthesis.sls.objectives import Custom, Scale
from slspy.systems.fir import LTIFIRSystem
from slspy.systems.lti import LTISystem

__all__ = ["IOP", "achievability_residual"]

_GENERIC = (Weighted, Scale, Custom)


def achievability_residual(G: np.ndarray, maps: dict[str, np.ndarray]) -> float:
    r"""Largest entry of both IOP achievability residuals, by numpy convolution.

    ``[I -G][X W; Y Z] - [I 0]`` and ``[X W; Y Z][-G; I] - [0; I]``, every
    coefficient (sequences zero-padded to a common length).
    """
    X, W, Y, Z = (np.asarray(maps[k]) for k in MAP_NAMES)
    p, m = G.shape[1:]

    def diff(a, b):
        n = max(a.shape[0], b.shape[0])
        out = np.zeros((n, *a.shape[1:]))
        out[: a.shape[0]] += a
        out[: b.shape[0]] -= b
        return out

    eye_p = np.eye(p)[None]
    eye_m = np.eye(m)[None]
    res = [
        diff(diff(X, fir_product(G, Y)), eye_p),  # X - G Y = I
        diff(W, fir_product(G, Z)),  # W - G Z = 0
        diff(W, fir_product(X, G)),  # -X G + W = 0
        diff(diff(Z, fir_product(Y, G)), eye_m),  # -Y G + Z = I
    ]
    return float(max(np.abs(r).max(initial=0.0) for r in res))


class IOP(SLS):
    r"""The Input-Output Parametrization with an FIR ``Y`` of horizon ``T``.

    For the plant ``y = G u + P_yw w``, ``z = P_zu u + P_zw w`` (an
    :class:`~slspy.LTIFIRSystem`), IOP designs the controller ``u = K y`` with
    ``K = Y X^{-1}`` by solving

    .. math::

        \min\ g(X, W, Y, Z) \quad \text{s.t.}\quad
        \begin{bmatrix} I & -G \end{bmatrix}
        \begin{bmatrix} X & W \\ Y & Z \end{bmatrix} = \begin{bmatrix} I & 0 \end{bmatrix},\
        \begin{bmatrix} X & W \\ Y & Z \end{bmatrix}
        \begin{bmatrix} -G \\ I \end{bmatrix} = \begin{bmatrix} 0 \\ I \end{bmatrix}.

    Convention: the solution set of the constraints is ``X = I + G Y``,
    ``W = G + G Y G``, ``Z = I + Y G``. ``Y`` is the free FIR parameter, with
    coefficients ``Y[0..T]`` (``Y[0]``, the controller's feed-through, is free;
    with ``G[0] != 0`` the loop needs ``X[0] = I + G[0] Y[0]`` invertible, which
    is checked). ``X, W, Z`` are the exact FIR products, longer than ``T + 1``,
    so the constraints hold to rounding for every ``Y``; they are *not* also
    forced to vanish beyond ``T`` (for a plant with more taps than ``T`` that
    would over-constrain ``Y``, and the problem is then infeasible). In closed
    loop ``[y; u] = [X W; Y Z - I] [d_y; d_u]`` for disturbances ``d_y`` at the
    plant's output and ``d_u`` at its input.

    The module mechanics are SLS's, inherited: ``+=`` / ``+``, the objective
    composition ``g = g_k(Phi, ... g_1(Phi, 0))``,
    :class:`~slspy.synthesis.result.SynthesisResult` and the solver status
    handling. Use :class:`slspy.iop.H2 <slspy.synthesis.iop.modules.H2>` and
    :class:`~slspy.synthesis.iop.modules.SupportMask`; user modules get an
    :class:`~slspy.synthesis.iop.variables.IOPVariables`.

    Parameters
    ----------
    horizon : int
        ``T`` >= 1.
    solver, solver_options, method
        As for :class:`~slspy.synthesis.sls.algorithm.SLS`. ``"direct"`` (and
        ``"auto"`` when every module has a :class:`GramForm`) solves the
        quadratic problem by one dense factorization of its Gram matrix.

    Warns
    -----
    StabilityWarning
        When the FIR plant approximates an open-loop unstable one
        (``system.source_spectral_radius >= 1``): FIR IOP does not stabilize
        such plants in practice (Zheng, Furieri, Kamgarpour and Li, 2019).

    Notes
    -----
    The result's ``maps`` are ``"X", "W", "Y", "Z"``; ``info`` reports
    ``achievability_residual`` (by numpy convolution) and ``n_variables``.
    """

    # -- hooks -------------------------------------------------------------------
    def check_system(self, system: Any) -> None:
        if isinstance(system, LTISystem):
            raise NotSupportedError(
                "IOP works on impulse responses: truncate the plant first, "
                "slspy.LTIFIRSystem.from_lti(system, taps=...)."
            )
        if not isinstance(system, LTIFIRSystem):
            raise NotSupportedError(f"IOP needs an LTIFIRSystem; got {type(system).__name__}.")
        if self.decomposition is True:
            raise NotSupportedError("IOP has no column decomposition; use decomposition='auto' or False.")
        if getattr(self.executor, "name", "serial") != "serial":
            raise NotSupportedError("IOP solves one problem; executor= applies to SLS's column decomposition only.")
        if system.n_inputs == 0 or system.n_outputs == 0:
            raise InvalidValueError("the system has no control inputs or no measurements; there is nothing to design.")
        for module in self.modules:
            inner = module.module if isinstance(module, Weighted) else module
            if type(inner).__module__.startswith("slspy.synthesis.sls") and not isinstance(inner, _GENERIC):
                raise NotSupportedError(
                    f"{inner!r} is an SLS module (it reads Phi_x, Phi_u, ...); use the IOP modules in slspy.iop."
                )

    def map_shapes(self, system: LTIFIRSystem) -> dict[str, tuple[int, int]]:
        return {"Y": (system.n_inputs, system.n_outputs)}

    def initial_masks(self, system: LTIFIRSystem) -> dict[str, np.ndarray]:
        """All of ``Y[0..T]`` free."""
        return {"Y": np.ones((self.horizon + 1, system.n_inputs, system.n_outputs), dtype=bool)}

    def default_modules(self, system: LTIFIRSystem) -> list[SLSConstraint]:
        """None: achievability holds by construction."""
        return []

    def make_controller(self, system: LTIFIRSystem, maps: dict[str, np.ndarray]) -> IOPController:
        return IOPController(X=maps["X"], Y=maps["Y"])

    # -- the workflow --------------------------------------------------------------
    def solve(self, system: LTIFIRSystem) -> SynthesisResult:
        """Build and solve the problem; return the :class:`~slspy.synthesis.result.SynthesisResult`."""
        self.check_system(system)
        rho = system.source_spectral_radius
        if rho is not None and rho >= 1.0:
            warnings.warn(
                f"the plant is open-loop unstable (spectral radius {rho:.6g} >= 1): FIR IOP does not stabilize "
                "unstable plants in practice (Zheng, Furieri, Kamgarpour and Li, 2019); check the closed loop "
                "(slspy.analysis.check_closed_loop_stability) or use SLS.",
                StabilityWarning,
                stacklevel=2,
            )
        t0 = time.perf_counter()
        modules = [*self.default_modules(system), *self.modules]
        masks = self.initial_masks(system)
        map_masks: dict[str, np.ndarray] = {}
        for module in modules:
            if isinstance(module, SLSConstraint):
                for name, mask in (module.support(system, self.horizon) or {}).items():
                    if name not in MAP_NAMES:
                        raise InvalidValueError(f"{module!r} constrains {name!r}; the IOP maps are {MAP_NAMES}.")
                    if name == "Y":
                        if mask.shape != masks["Y"].shape:
                            raise InvalidValueError(
                                f"{module!r} returned a mask of shape {mask.shape} for Y; expected {masks['Y'].shape}."
                            )
                        masks["Y"] = masks["Y"] & mask
                    else:
                        prev = map_masks.get(name)
                        map_masks[name] = mask if prev is None else prev & mask
        phi = IOPVariables(system, self.horizon, masks["Y"])
        for name, mask in map_masks.items():
            if mask.shape != phi.map_shape(name):
                raise InvalidValueError(f"a mask for {name} has shape {mask.shape}; expected {phi.map_shape(name)}.")
        constraints = [m for m in modules if isinstance(m, SLSConstraint)]
        equalities = self._collect_equalities(phi, constraints)
        mask_eqs = [masked_equalities(phi, name, mask) for name, mask in map_masks.items()]
        n = phi.n_variables
        use_direct = self.method in ("direct", "auto") and equalities is not None
        form = self._gram_form(phi, modules) if use_direct else None
        if self.method == "direct" and form is None:
            raise NotSupportedError(
                "method='direct' needs quadratic objectives (with compose_gram) and equality constraints only; "
                "use method='cvxpy' (or 'auto') for these modules."
            )
        info: dict[str, Any] = {"n_variables": n}
        if form is not None:
            E, e = self._stack([*mask_eqs, *equalities], n)
            build = time.perf_counter() - t0
            t1 = time.perf_counter()
            v = _solve_gram(form, E, e)
            solve_time = time.perf_counter() - t1
            value = form.value(v)
            status, solver = "optimal", "direct-gram"
            phi.set_value(v)
        else:
            eqs = None if equalities is None else [*mask_eqs, *equalities]
            if eqs is None and mask_eqs:
                # Constraints that add their own cvxpy constraints: the masks on X, W, Z still hold.
                phi.add_constraints([phi.expression(E) == e for E, e in mask_eqs])
            status, value, built_at, timing, solver = self._solve_conic(phi, modules, constraints, eqs)
            build, solve_time = built_at - t0, timing["compile_time"] + timing["solver_time"]
            info.update(timing)
        maps = {name: phi.value(name) for name in MAP_NAMES}
        info["achievability_residual"] = achievability_residual(system.G, maps)
        info["taps"] = {name: maps[name].shape[0] for name in MAP_NAMES}
        return self._finish(
            system, maps, status=status, value=value, build=build, solve_time=solve_time, solver=solver, info=info
        )

    @staticmethod
    def _gram_form(phi: IOPVariables, modules: list[SLSObjective]) -> GramForm | None:
        form = GramForm.zero(phi.n_variables)
        for module in modules:
            form = compose_gram(module, phi, form)
            if form is None:
                return None
        return form


def _solve_gram(form: GramForm, E: sp.csr_array, e: np.ndarray) -> np.ndarray:
    """``argmin v'Hv + 2g'v`` subject to ``E v = e`` (dense; raises InfeasibleError)."""
    H, g = form.H, form.g
    n, k = H.shape[0], E.shape[0]
    if n == 0:
        return np.zeros(0)
    if k == 0:
        try:
            return la.cho_solve(la.cho_factor(H), -g)
        except la.LinAlgError:
            return la.lstsq(H, -g, lapack_driver="gelsy")[0]
    # Mask equalities on X, W, Z are often badly conditioned (singular values that
    # decay smoothly): a rank-revealing null-space solve keeps the numerically
    # constrained directions constrained, as a conic solver does.
    v = solve_dense_equality_qp(2 * H, -2 * g, E, e, tol=1e-8)
    if v is None:
        raise InfeasibleError(
            "the support constraints on X, W, Z cannot be met: relax the masks or lengthen the horizon."
        )
    return v
