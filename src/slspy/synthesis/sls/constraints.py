"""Constraint modules for SLS: achievability, locality, support masks."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, as_mask, as_matrix, as_real
from slspy.exceptions import DimensionError, InvalidValueError, LocalityWarning
from slspy.synthesis.core.achievability import (
    VariableLayout,
    build_equations,
    output_feedback_equations,
    state_feedback_equations,
)
from slspy.synthesis.core.locality import boolean_matmul, locality_patterns
from slspy.synthesis.core.modules import Constraint
from slspy.synthesis.core.modules import _owner as _owner
from slspy.synthesis.sls.maps import SLSVariables
from slspy.synthesis.sls.modules import SLSConstraint


def _overrides_more(module: Any) -> bool:
    """Whether a subclass adds cvxpy constraints, supports or an objective term to an achievability module."""
    cls = type(module)
    return any(_owner(cls, hook) is not Constraint for hook in ("constraints", "support", "compose"))


def _as_bool(matrix: Any) -> sp.csr_array:
    out = sp.csr_array(matrix, dtype=bool)
    out.eliminate_zeros()
    out.sort_indices()
    return out

__all__ = [
    "LocalityWarning",
    "Achievability",
    "StateFeedbackAchievability",
    "OutputFeedbackAchievability",
    "Locality",
    "SupportMask",
    "locality_patterns",
]


class Achievability(SLSConstraint):
    """Base of the achievability modules: the SLS affine subspace.

    The algorithm adds the right subclass for the system unless the module
    list already holds an :class:`Achievability` (a user's variant replaces
    the built-in one). Subclasses implement :meth:`equalities`.

    See Also
    --------
    StateFeedbackAchievability : the built-in state-feedback subclass.
    OutputFeedbackAchievability : the built-in output-feedback subclass.
    slspy.sls.ApproximateAchievability : a relaxed variant.

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import Achievability, StateFeedbackAchievability
    >>> issubclass(StateFeedbackAchievability, Achievability), issubclass(Achievability, slspy.sls.SLSConstraint)
    (True, True)
    """

    parametrization = "sls"


class StateFeedbackAchievability(Achievability):
    r"""``[zI - A, -B2] [Phi_x; Phi_u] = I`` for FIR maps of horizon ``T``.

    Coefficient-wise, for ``tau = 0..T`` (with ``Phi_x[0] = Phi_u[0] = 0`` and
    ``Phi_x[T+1] = 0``):
    ``Phi_x[tau+1] - A Phi_x[tau] - B2 Phi_u[tau] = I if tau == 0 else 0``,
    so ``Phi_x[1] = I`` and ``A Phi_x[T] + B2 Phi_u[T] = 0``.

    See Also
    --------
    OutputFeedbackAchievability : the output-feedback equations.
    Achievability : the base class.

    Examples
    --------
    A solution satisfies ``Phi_x[1] = I`` and ``Phi_x[tau+1] = A Phi_x[tau] + B2 Phi_u[tau]``:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4)
    >>> result = (SLS(horizon=8) + H2()).solve(plant)
    >>> x, u = result.maps["x"], result.maps["u"]
    >>> residual = max(abs(x[t + 1] - plant.A @ x[t] - plant.B2 @ u[t]).max() for t in range(1, 8))
    >>> end = abs(plant.A @ x[8] + plant.B2 @ u[8]).max()  # Phi_x[T+1] = 0
    >>> bool(np.allclose(x[1], np.eye(4))), bool(residual < 1e-10), bool(end < 1e-10)
    (True, True, True)
    """

    supports_output_feedback = False

    @property
    def column_separable(self) -> bool:
        # the column paths build exactly these equations in every local problem
        return _owner(type(self), "equalities") is StateFeedbackAchievability and not _overrides_more(self)

    def equalities(self, phi: SLSVariables):
        s = phi.system
        eqs = build_equations(VariableLayout.from_variables(phi), state_feedback_equations(s.A, s.B2, phi.horizon))
        return [(eqs.E, eqs.e)]


class OutputFeedbackAchievability(Achievability):
    r"""Both output-feedback affine sets, for FIR maps of horizon ``T``.

    .. math::

        [zI - A,\ -B_2] \begin{bmatrix}\Phi_{xx} & \Phi_{xy}\\ \Phi_{ux} & \Phi_{uy}\end{bmatrix} = [I\ 0],
        \qquad
        \begin{bmatrix}\Phi_{xx} & \Phi_{xy}\\ \Phi_{ux} & \Phi_{uy}\end{bmatrix}
        \begin{bmatrix}zI - A\\ -C_2\end{bmatrix} = \begin{bmatrix}I\\ 0\end{bmatrix},

    coefficient-wise for ``tau = 0..T`` with every map zero at ``T+1``.
    ``Phi_xx, Phi_ux, Phi_xy`` are strictly proper; ``Phi_uy[0]`` is free.
    The design is for ``D22 = 0``; the controller handles ``D22`` (it feeds
    back ``y - D22 u``).

    See Also
    --------
    StateFeedbackAchievability : the state-feedback equation.
    Achievability : the base class.

    Examples
    --------
    The first equation, coefficient by coefficient: ``Phi_xx[1] = I`` and
    ``Phi_xx[t+1] = A Phi_xx[t] + B2 Phi_ux[t]``:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4, sensor_density=0.5, measurement_noise=0.1)
    >>> result = (SLS(horizon=8) + H2()).solve(plant)
    >>> xx, ux = result.maps["xx"], result.maps["ux"]
    >>> residual = max(abs(xx[t + 1] - plant.A @ xx[t] - plant.B2 @ ux[t]).max() for t in range(1, 8))
    >>> bool(np.allclose(xx[1], np.eye(4))), bool(residual < 1e-10)
    (True, True)
    """

    supports_state_feedback = False

    @property
    def two_sided(self) -> bool:
        """Whether these are exactly the built-in equations (the two-sided output-feedback path builds them)."""
        return _owner(type(self), "equalities") is OutputFeedbackAchievability and not _overrides_more(self)

    def equalities(self, phi: SLSVariables):
        s = phi.system
        eqs = build_equations(VariableLayout.from_variables(phi),
                              output_feedback_equations(s.A, s.B2, s.C2, phi.horizon))
        return [eqs.part(q) for q in range(4)]


class Locality(SLSConstraint):
    """Locality and communication-delay constraints (``d``-hop, ``comm_speed``, ``act_delay``).

    Parameters
    ----------
    d : int
        Locality radius: ``Phi_x[tau]`` lives on ``C^(d-1)`` (``d = 1`` is the diagonal).
    comm_speed : float, default 1
        Communication hops per time step (relative to the plant's propagation).
    act_delay : float, default 0
        Actuation delay, in time steps.
    graph : array_like, optional
        The communication graph; default ``|A| > 0``.

    See Also
    --------
    locality_patterns : the supports it allows.
    slspy.sls.smallest_feasible_locality : the smallest feasible ``d``.
    slspy.codegen.nodes.split : one controller per node for a localized design.

    Notes
    -----
    See :func:`~slspy.synthesis.core.locality.locality_patterns` for the exact convention. Output feedback
    gets ``Phi_xx`` on the state pattern, ``Phi_ux`` on its actuator image,
    ``Phi_xy`` on the state pattern read through the sensors
    (``supp Phi_x[tau] |C2|' > 0``) and ``Phi_uy`` on the actuator image of that
    (``Phi_uy[0]`` on ``|B2|' |C2|'``).

    Examples
    --------
    On a chain ``hops(i, j) = |i - j|``: ``Phi_x`` is zero beyond ``d - 1`` hops, and the localized
    optimum costs at least the centralized one:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(8)
    >>> from slspy.sls import Locality
    >>> local = (SLS(horizon=10) + H2() + Locality(d=3)).solve(plant)
    >>> central = (SLS(horizon=10) + H2()).solve(plant)
    >>> far = np.abs(np.subtract.outer(np.arange(8), np.arange(8))) > 2
    >>> float(np.abs(local.maps["x"][:, far]).max()), bool(local.objective_value >= central.objective_value)
    (0.0, True)
    """

    parametrization = "sls"

    def __init__(self, *, d: int, comm_speed: float = 1.0, act_delay: float = 0.0, graph: Any = None) -> None:
        self.d = as_count(d, "d", minimum=1)
        comm_speed = as_real(comm_speed, "comm_speed", minimum=0.0)
        act_delay = as_real(act_delay, "act_delay", minimum=0.0)
        if comm_speed == 0:
            raise InvalidValueError("comm_speed must be > 0 (information must travel).")
        self.comm_speed = comm_speed
        self.act_delay = act_delay
        # validated here: a NaN would count as an edge on one path and as none on another
        self.graph = None if graph is None else as_matrix(graph, "graph", allow_sparse=True, allow_bool=True)
        if self.graph is not None and self.graph.shape[0] != self.graph.shape[1]:
            raise DimensionError(
                f"graph must be a square (n_states x n_states) adjacency matrix; got shape {self.graph.shape}."
            )

    def __repr__(self) -> str:
        return f"Locality(d={self.d}, comm_speed={self.comm_speed:g}, act_delay={self.act_delay:g})"

    #: the default graph ``|A| > 0`` counts as (nearly) complete above this share of connected pairs
    complete_share: float = 0.9
    #: ... or, above ``dense_share`` of the pairs, when its off-diagonal entries span more than this ratio
    magnitude_spread: float = 1e8
    dense_share: float = 0.25

    def graph_warning(self, system: Any) -> str | None:
        """Why this Locality will restrict (almost) nothing on ``system``, or ``None``.

        Only for the default graph (``graph=None``, ``|A| > 0``) on four states or more: when at least
        :attr:`complete_share` of the ordered pairs of distinct states are coupled, or at least
        :attr:`dense_share` are and the coupled entries span more than :attr:`magnitude_spread` (the mark of
        a zero-order-hold discretization, whose ``A = expm(A_c dt)`` couples every pair of a connected
        network, most of them by negligible entries). :class:`~slspy.SLS` warns with it
        (:class:`LocalityWarning`) when it checks the system.
        """
        n = system.n_states
        if self.graph is not None or n < 4:
            return None
        A = sp.coo_array(system.A)
        off = (A.row != A.col) & (A.data != 0)
        share = float(np.count_nonzero(off)) / (n * (n - 1))
        values = np.abs(A.data[off])
        spread = float(values.max() / values.min()) if values.size else 1.0
        if share >= self.complete_share:
            how = "complete" if share == 1.0 else f"nearly complete ({share:.0%} of the pairs of states coupled)"
            why = f"its default communication graph |A| > 0 is {how}"
        elif share >= self.dense_share and spread > self.magnitude_spread:
            why = (f"its default communication graph |A| > 0 couples {share:.0%} of the pairs of states, through "
                   f"entries that span {spread:.1e} (from {values.min():.1e} to {values.max():.1e})")
        else:
            return None
        return (f"{self!r} restricts (almost) nothing on this plant: {why}, so a disturbance may be answered "
                "everywhere within a step or two and the design is (nearly) the centralized one. A zero-order-hold "
                "discretization (control.c2d) makes A dense even when the physical coupling is sparse: pass the "
                "physical coupling as Locality(d=..., graph=G), for example G = abs(A_continuous) > 0 (see "
                "docs/sls.md, 'Discretization and locality').")

    def patterns(self, system: Any, horizon: int):
        graph = system.A if self.graph is None else self.graph
        if sp.csr_array(graph).shape != (system.n_states, system.n_states):
            raise DimensionError(
                f"graph must be {system.n_states}x{system.n_states}; got {np.shape(graph)}."
            )
        return locality_patterns(
            graph, system.B2, horizon=horizon, d=self.d, comm_speed=self.comm_speed, act_delay=self.act_delay
        )

    def sparse_support(self, system: Any, horizon: int) -> dict[str, list[sp.csr_array]]:
        """The same supports as :meth:`support`, one sparse boolean matrix per ``tau = 0..T``.

        Built on :func:`locality_patterns` (sparse throughout, so it scales to
        very large networks); taps with equal supports share one object.
        """
        px, pu = self.patterns(system, horizon)
        n, m, p = system.n_states, system.n_inputs, system.n_outputs
        canon: dict[int, sp.csr_array] = {}

        def once(matrix):
            key = id(matrix)
            if key not in canon:
                canon[key] = _as_bool(matrix)
            return canon[key]

        sx = [_as_bool(sp.csr_array((n, n)))] + [once(a) for a in px]
        su = [_as_bool(sp.csr_array((m, n)))] + [once(a) for a in pu]
        if system.state_feedback:
            return {"x": sx, "u": su}
        absC = _as_bool(sp.csr_array(system.C2) != 0).T.tocsr()  # (n, p)
        absB = _as_bool(sp.csr_array(system.B2) != 0).T.tocsr()  # (m, n)
        xy_of: dict[int, sp.csr_array] = {}
        uy_of: dict[int, sp.csr_array] = {}
        for a in sx[1:]:
            if id(a) not in xy_of:
                xy = _as_bool(boolean_matmul(a, absC))
                xy_of[id(a)] = xy
                uy_of[id(a)] = _as_bool(boolean_matmul(absB, xy))
        sxy = [_as_bool(sp.csr_array((n, p)))] + [xy_of[id(a)] for a in sx[1:]]
        suy = [_as_bool(boolean_matmul(absB, absC))] + [uy_of[id(a)] for a in sx[1:]]
        return {"xx": sx, "ux": su, "xy": sxy, "uy": suy}

    def support(self, system: Any, horizon: int) -> dict[str, np.ndarray]:
        """Dense masks ``(T+1, rows, cols)``: :meth:`sparse_support`'s taps, made dense (one implementation)."""
        out = {}
        for name, taps in self.sparse_support(system, horizon).items():
            dense: dict[int, np.ndarray] = {}
            arr = np.zeros((len(taps), *taps[0].shape), dtype=bool)
            for t, tap in enumerate(taps):
                if id(tap) not in dense:
                    dense[id(tap)] = tap.toarray()
                arr[t] = dense[id(tap)]
            out[name] = arr
        return out


_as_mask = as_mask  # the check lives in slspy._validation (IOP's SupportMask uses it too)


class SupportMask(SLSConstraint):
    """Arbitrary support masks: entries outside a mask are structurally zero.

    ``masks`` maps a closed-loop map name (``"x"``, ``"u"``, ``"xx"``, ...) to a
    boolean array of shape ``(rows, cols)`` (the same for every ``tau``) or
    ``(T+1, rows, cols)`` (one per ``tau``).

    See Also
    --------
    Locality : masks from a communication graph.
    slspy.iop.SupportMask : the IOP counterpart.

    Examples
    --------
    A decentralized ``Phi_u`` (diagonal) is zero off the diagonal:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plant = slspy.systems.chain(4)
    >>> from slspy.sls import SupportMask
    >>> result = (SLS(horizon=8) + H2() + SupportMask({"u": np.eye(4, dtype=bool)})).solve(plant)
    >>> float(np.abs(result.maps["u"][:, ~np.eye(4, dtype=bool)]).max())
    0.0
    """

    parametrization = "sls"

    def __init__(self, masks: dict[str, Any]) -> None:
        if not isinstance(masks, dict) or not masks:
            raise InvalidValueError("SupportMask needs a non-empty dict {map name: boolean mask}.")
        self.masks = {k: _as_mask(v, f"the mask for Phi_{k}") for k, v in masks.items()}

    def support(self, system: Any, horizon: int) -> dict[str, np.ndarray]:
        n, m, p = system.n_states, system.n_inputs, system.n_outputs
        if system.state_feedback:
            shapes = {"x": (n, n), "u": (m, n)}
        else:
            shapes = {"xx": (n, n), "ux": (m, n), "xy": (n, p), "uy": (m, p)}
        out = {}
        for name, mask in self.masks.items():
            if name not in shapes:
                raise InvalidValueError(
                    f"SupportMask names Phi_{name}, but this system's maps are {sorted(shapes)}."
                )
            if mask.shape[-2:] != shapes[name]:
                raise DimensionError(
                    f"the mask for Phi_{name} must be {shapes[name]} (or ({horizon + 1}, *{shapes[name]}) per tau); "
                    f"got {mask.shape}."
                )
            if mask.ndim == 2:
                mask = np.broadcast_to(mask, (horizon + 1, *mask.shape))
            if mask.ndim != 3 or mask.shape[0] != horizon + 1:
                raise DimensionError(
                    f"mask for Phi_{name} must be (rows, cols) or ({horizon + 1}, rows, cols); got {mask.shape}."
                )
            out[name] = mask
        return out
