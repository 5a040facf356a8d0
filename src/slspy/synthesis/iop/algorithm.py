r"""The Input-Output Parametrization (IOP) as a modular SynthesisAlgorithm."""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy._validation import check_memory
from slspy.controllers.iop import IOPController
from slspy.exceptions import (
    DimensionError,
    InfeasibleError,
    InvalidValueError,
    NotSupportedError,
    StabilityWarning,
)
from slspy.fir import as_fir, fir_product
from slspy.synthesis.core.algorithm import ModularAlgorithm
from slspy.synthesis.core.kkt import solve_dense_equality_qp
from slspy.synthesis.core.modules import Constraint, Weighted
from slspy.synthesis.core.paths import Cost, CvxpyPath, Solution, SolvePath, not_quadratic_reason
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.core.quadratic import GramForm
from slspy.synthesis.iop.modules import masked_equalities
from slspy.synthesis.iop.variables import MAP_NAMES, IOPVariables
from slspy.synthesis.result import SynthesisResult
from slspy.systems.fir import LTIFIRSystem
from slspy.systems.lti import LTISystem

la = lazy_module("scipy.linalg")

__all__ = ["IOP", "GramPath", "achievability_residual"]


def achievability_residual(G: np.ndarray, maps: dict[str, np.ndarray]) -> float:
    r"""Largest entry of both IOP achievability residuals, by numpy convolution.

    ``[I -G][X W; Y Z] - [I 0]`` and ``[X W; Y Z][-G; I] - [0; I]``, every
    coefficient (sequences zero-padded to a common length).

    See Also
    --------
    IOP : solves under these constraints.

    Examples
    --------
    A solution satisfies both achievability equations to rounding:

    >>> import slspy
    >>> from slspy.iop import IOP, H2
    >>> chain = slspy.systems.chain(3)
    >>> plant = slspy.LTIFIRSystem.from_lti(chain, taps=30)
    >>> from slspy.iop import achievability_residual
    >>> result = (IOP(horizon=4) + H2()).solve(plant)
    >>> bool(achievability_residual(plant.G, result.maps) < 1e-12)
    True
    """
    G = as_fir(G, "G")
    if not isinstance(maps, Mapping) or not set(MAP_NAMES) <= set(maps):
        raise InvalidValueError(f"maps must be a mapping holding {MAP_NAMES}; got "
                                f"{sorted(maps) if isinstance(maps, Mapping) else type(maps).__name__}.")
    X, W, Y, Z = (as_fir(maps[k], f"maps[{k!r}]") for k in MAP_NAMES)
    p, m = G.shape[1:]
    for name, a, shape in (("X", X, (p, p)), ("W", W, (p, m)), ("Y", Y, (m, p)), ("Z", Z, (m, m))):
        if a.shape[1:] != shape:
            raise DimensionError(f"maps[{name!r}] must have coefficients of shape {shape} for G of shape "
                                 f"{G.shape[1:]}; got {a.shape[1:]}.")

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


class IOP(ModularAlgorithm):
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

    The module mechanics are the synthesis core's, shared with SLS: ``+=`` /
    ``+``, the objective composition ``g = g_k(Phi, ... g_1(Phi, 0))``, the
    solve paths, :class:`~slspy.synthesis.result.SynthesisResult` and the
    solver status handling. Use :class:`slspy.iop.H2 <slspy.synthesis.iop.modules.H2>` and
    :class:`~slspy.synthesis.iop.modules.SupportMask`; user modules get an
    :class:`~slspy.synthesis.iop.variables.IOPVariables`.

    Parameters
    ----------
    horizon : int
        ``T`` >= 1.
    solver, solver_options, method, memory_limit, time_limit
        As for :class:`~slspy.SLS`. The paths are ``"direct-gram"``
        (:class:`GramPath`: quadratic objectives, one dense rank-revealing
        solve on the Gram matrix) and ``"cvxpy"``.

    Warns
    -----
    StabilityWarning
        When the FIR plant approximates an open-loop unstable one
        (``system.source_spectral_radius >= 1``): FIR IOP does not stabilize
        such plants in practice (Zheng, Furieri, Kamgarpour and Li, 2019).

    See Also
    --------
    slspy.sls.SLS : System Level Synthesis on a state-space plant.
    slspy.iop.H2 : the objective of the example.
    slspy.systems.LTIFIRSystem : the plant form it works with.

    Notes
    -----
    The result's ``maps`` are ``"X", "W", "Y", "Z"``; ``info`` reports
    ``achievability_residual`` (by numpy convolution) and ``n_variables``.

    Examples
    --------
    The IOP optimum of the H2 objective is the LQR cost ``trace(P)`` of the Riccati
    equation (the paper's Section V; ``Q = R = I``, ``B1 = I``):

    >>> import numpy as np
    >>> import scipy.linalg as la
    >>> import slspy
    >>> from slspy.iop import IOP, H2
    >>> chain = slspy.systems.chain(3)
    >>> plant = slspy.LTIFIRSystem.from_lti(chain, taps=30)
    >>> result = (IOP(horizon=10) + H2()).solve(plant)
    >>> P = la.solve_discrete_are(chain.A, chain.B2, np.eye(3), np.eye(3))
    >>> bool(np.isclose(result.objective_value, np.trace(P), rtol=1e-9))
    True
    """

    parametrization = "iop"

    # -- hooks -------------------------------------------------------------------
    def check_system(self, system: Any) -> None:
        super().check_system(system)
        if isinstance(system, LTISystem):
            raise NotSupportedError(
                "IOP works on impulse responses: truncate the plant first, "
                "slspy.LTIFIRSystem.from_lti(system, taps=...)."
            )
        if not isinstance(system, LTIFIRSystem):
            raise NotSupportedError(f"IOP needs an LTIFIRSystem; got {type(system).__name__}.")
        if system.n_inputs == 0 or system.n_outputs == 0:
            raise InvalidValueError("the system has no control inputs or no measurements; there is nothing to design.")
        self.warn_blind_objectives(system, _blind_reason, "P_yw, P_zu, P_zw")

    def map_shapes(self, system: LTIFIRSystem) -> dict[str, tuple[int, int]]:
        return {"Y": (system.n_inputs, system.n_outputs)}

    def initial_masks(self, system: LTIFIRSystem) -> dict[str, np.ndarray]:
        """All of ``Y[0..T]`` free."""
        return {"Y": np.ones((self.horizon + 1, system.n_inputs, system.n_outputs), dtype=bool)}

    def _supports(self, problem: SynthesisProblem) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``(mask of Y, masks of X, W, Z)`` from every constraint's support (once per solve)."""
        def build():
            s = problem.system
            check_memory(2.0 * (self.horizon + 1) * s.n_inputs * s.n_outputs,
                         f"the support mask of Y over {self.horizon + 1} taps", limit=self.memory_limit,
                         advice="Use a shorter horizon.")
            masks = self.initial_masks(problem.system)
            map_masks: dict[str, np.ndarray] = {}
            for module in problem.constraints:
                for name, mask in (module.support(problem.system, self.horizon) or {}).items():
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
            return masks["Y"], map_masks

        return problem.memo("iop_supports", build)

    def build_masks(self, problem: SynthesisProblem) -> dict[str, np.ndarray]:
        return {"Y": self._supports(problem)[0]}

    def count_variables(self, problem: SynthesisProblem) -> int:
        s = problem.system
        if type(self).initial_masks is IOP.initial_masks and not any(
                type(m).support is not Constraint.support for m in problem.constraints):
            # every entry of Y is free: counted without building the dense mask (4 GB at T = 10^9)
            return (self.horizon + 1) * s.n_inputs * s.n_outputs
        return int(self._supports(problem)[0].sum())

    def make_variables(self, problem: SynthesisProblem) -> IOPVariables:
        phi = IOPVariables(problem.system, self.horizon, problem.masks["Y"])
        for name, mask in self._supports(problem)[1].items():
            if mask.shape != phi.map_shape(name):
                raise InvalidValueError(f"a mask for {name} has shape {mask.shape}; expected {phi.map_shape(name)}.")
        return phi

    def structural_equalities(self, problem: SynthesisProblem) -> list[Any]:
        """The masks on ``X``, ``W``, ``Z``: linear equalities on ``Y``."""
        phi = problem.variables
        return [masked_equalities(phi, name, mask) for name, mask in self._supports(problem)[1].items()]

    def expected_maps(self, system: Any) -> tuple[str, ...]:
        return MAP_NAMES

    def read_maps(self, phi: IOPVariables) -> dict[str, np.ndarray]:
        return {name: phi.value(name) for name in MAP_NAMES}

    def postprocess(self, problem: SynthesisProblem, solution: Solution) -> None:
        maps = solution.maps
        solution.info["achievability_residual"] = achievability_residual(problem.system.G, maps)
        solution.info["taps"] = {name: maps[name].shape[0] for name in MAP_NAMES}

    def cost_profile(self, problem: SynthesisProblem) -> str:
        return "dense"  # the objective is a dense Gram matrix

    def make_controller(self, system: LTIFIRSystem, maps: dict[str, np.ndarray]) -> IOPController:
        return IOPController(X=maps["X"], Y=maps["Y"])

    # -- the workflow --------------------------------------------------------------
    def _solve_checked(self, system: LTIFIRSystem) -> SynthesisResult:
        rho = system.source_spectral_radius
        if rho is not None and rho >= 1.0:
            warnings.warn(
                f"the plant is open-loop unstable (spectral radius {rho:.6g} >= 1): FIR IOP does not stabilize "
                "unstable plants in practice (Zheng, Furieri, Kamgarpour and Li, 2019); check the closed loop "
                "(slspy.analysis.check_closed_loop_stability) or use SLS.",
                StabilityWarning,
                stacklevel=3,
            )
        return super()._solve_checked(system)


def _blind_reason(module: Any, system: LTIFIRSystem) -> str | None:
    """Why an objective on ``P_zw + P_zu Y P_yw`` (a module with ``P_*`` weights) cannot see ``Y``, or ``None``."""
    while isinstance(module, Weighted):
        module = module.module
    weights = getattr(module, "weights", None)
    if not isinstance(weights, dict) or not {"P_zu", "P_yw"} <= set(weights):
        return None
    P_zu, P_yw = (np.asarray(getattr(system, k) if weights[k] is None else weights[k]) for k in ("P_zu", "P_yw"))
    if P_zu.shape[-2] == 0:
        return "there are no performance outputs z (P_zu has 0 rows)"
    if P_yw.shape[-1] == 0:
        return "there are no disturbances w (P_yw has 0 columns)"
    if not np.any(P_zu):
        return "the performance output z does not depend on the input (P_zu = 0)"
    if not np.any(P_yw):
        return "the disturbance w does not reach the measurement (P_yw = 0)"
    return None


class GramPath(SolvePath):
    """Quadratic IOP objectives: one dense rank-revealing solve on the Gram matrix (``"direct-gram"``).

    See Also
    --------
    slspy.iop.GramForm : the objective form it solves.
    slspy.sls.RiccatiPath : a path of the SLS side.

    Examples
    --------
    >>> import slspy
    >>> from slspy.iop import IOP, H2
    >>> chain = slspy.systems.chain(3)
    >>> plant = slspy.LTIFIRSystem.from_lti(chain, taps=30)
    >>> result = (IOP(horizon=4) + H2()).solve(plant)
    >>> result.info["path"] == slspy.iop.GramPath().name == "direct-gram"
    True
    """

    name = "direct-gram"
    family = "direct"

    def accepts(self, problem: SynthesisProblem) -> str | None:
        return not_quadratic_reason(problem)

    def estimate(self, problem: SynthesisProblem) -> Cost:
        n = float(max(problem.n_variables_estimate, 1))
        # the Gram matrix by FFT and its gathering (n^2), the dense solve (n^3): fitted to benchmarks/paths.py
        return Cost(0.05 + 6e-8 * n**2 + 3e-11 * n**3, 48.0 * n**2)

    def solve(self, problem: SynthesisProblem) -> Solution:
        form = problem.quadratic
        phi = problem.variables
        E, e = problem.stacked_equalities()
        built_at = time.perf_counter()
        v = _solve_gram(form, E, e)
        solve_time = time.perf_counter() - built_at
        phi.set_value(v)
        info = {"n_variables": phi.n_variables}
        for module in problem.modules:
            info.update(module.report(phi))
        return Solution(maps=problem.algorithm.read_maps(phi), value=form.value(v), solver=self.name,
                        solve_time=solve_time, built_at=built_at, info=info, variables=phi)


IOP._paths = (GramPath(), CvxpyPath())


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
