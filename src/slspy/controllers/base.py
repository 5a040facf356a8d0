"""The ControllerModel conceptual component."""

from __future__ import annotations

import math
import os
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from slspy import _validation
from slspy._io.registry import register_controller_base
from slspy._validation import as_positive_float, check_memory
from slspy.exceptions import DataFileError, DimensionError, NotSupportedError, SLSpyError

__all__ = ["ControllerModel"]


class ControllerModel(ABC):
    """A controller in the time domain: measurement ``y[t]`` in, control ``u[t]`` out.

    For python-control users: :meth:`to_control` returns ``K(z)`` as a
    ``control.StateSpace`` from ``y`` to ``u``. slspy's sign convention is
    ``u = K y`` (the sign is inside ``K``), which python-control calls
    *positive* feedback: close the loop with ``control.feedback(P, K, sign=+1)``
    (the default ``sign=-1`` would apply ``u = -K y``, usually an unstable loop).

    Declared dimensions: ``n_measurements`` (length of ``y``) and ``n_controls``
    (length of ``u``).

    What a subclass overrides, and when the framework calls it:

    ``reset()``
        Called by :class:`~slspy.Simulator` at the start of every run; it
        clears the internal state so that runs are independent.
    ``output(y) -> u``
        Called once or more per time step with the current measurement; it
        must not change the internal state (the simulator may call it several
        times while it resolves an algebraic loop).
    ``update(y, u)``
        Called once per time step after ``y[t]`` and ``u[t]`` are settled; it
        advances the internal state.

    Optional hook: :attr:`feedthrough` returns ``K0`` when ``output`` is affine
    in ``y`` (``output(y) = output(0) + K0 y``); the simulator then solves the
    loop with a linear plant exactly. ``None`` (the default) means the
    controller is nonlinear or its feed-through is unknown.

    Persistence: the built-in controllers :meth:`save` to an ``.npz`` file
    (see :mod:`slspy.persistence`) and :meth:`load` back; they pickle too, and
    their public arrays stay read-only after unpickling. A user subclass is
    saved by pickling (or by overriding :meth:`save` / :meth:`load`).

    See Also
    --------
    slspy.controllers.StaticController : a built-in controller, ``u = K y``.
    slspy.controllers.StateSpaceController : a built-in controller with state.
    slspy.testing.check_controller : checks that a subclass keeps the contract.
    slspy.codegen.to_c : C code for the built-in linear controllers.

    Examples
    --------
    The class is abstract; every synthesis returns one:

    >>> import slspy
    >>> controller = slspy.LQR().synthesize(slspy.systems.chain(3))
    >>> isinstance(controller, slspy.ControllerModel), controller.n_measurements, controller.n_controls
    (True, 3, 3)
    """

    n_measurements: int
    n_controls: int
    #: The sampling time of the plant this controller was synthesized for (``None``: unknown); a synthesis
    #: sets it from the plant's ``dt``, :meth:`to_control` uses it, and :meth:`save` keeps it.
    sampling_time: float | None = None

    #: Public attributes holding arrays (or SparseFIRMap) that are read-only; unpickling marks them again.
    _readonly_attributes: tuple[str, ...] = ()

    @abstractmethod
    def reset(self) -> None:
        """Clear the internal state."""

    @abstractmethod
    def output(self, y: np.ndarray) -> np.ndarray:
        """The control ``u[t]`` for measurement ``y[t]``; no state change."""

    @abstractmethod
    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        """Advance the internal state with the settled ``y[t]`` and ``u[t]``."""

    @property
    def feedthrough(self) -> np.ndarray | None:
        """``K0`` if ``output`` is affine in ``y``; ``None`` otherwise."""
        return None

    def to_statespace(self, *, max_bytes: float | None = None, order: int | None = None, tol: float | None = None):
        r"""A state-space realization ``(A_K, B_K, C_K, D_K)`` of ``K(z)``, from ``y`` to ``u``.

        Returned as a :class:`~slspy.controllers.StateSpaceController` (for a
        python-control ``StateSpace``, use :meth:`to_control`). Not every
        controller has one; the default raises :class:`~slspy.NotSupportedError`.
        A subclass that overrides it accepts these keywords; the simplest way is
        ``full.to_statespace(order=order, tol=tol, max_bytes=max_bytes)`` on its
        full realization ``full``.

        Parameters
        ----------
        max_bytes : float, optional
            Memory allowed for the dense realization (and its reduction); default
            what the machine has available now. A larger one raises
            :class:`~slspy.ResourceLimitError` before anything is allocated.
        order : int, optional
            Export a reduced-order realization with ``order`` states, by balanced
            truncation of the full one (:func:`slspy.controllers.balanced_truncation`).
        tol : float, optional
            Export the smallest balanced truncation whose error bound is at most
            ``tol``. Pass ``order`` or ``tol``, not both; with neither the full
            realization is returned.

        Returns
        -------
        StateSpaceController
            With ``order`` or ``tol``, its ``reduction`` attribute
            (:class:`~slspy.controllers.BalancedTruncation`) holds the Hankel
            singular values of the full realization and the bound
            ``error_bound = 2 * sum(discarded Hankel singular values)`` on
            ``max_w ||K(e^{jw}) - K_r(e^{jw})||_2``. How much of that error the
            closed loop tolerates is a property of the loop: a reduced
            controller keeps the loop stable when the bound is below the
            stability margin ``1 / ||(I - P_{yu} K)^{-1} P_{yu}||_inf`` (small-gain
            theorem; ``K`` and ``K_r`` are both stable, so their difference is).

        Notes
        -----
        What the poles of the exported realization mean: they are the poles of
        the controller ``K(z)`` alone (with its non-minimal part), not those of
        the closed loop. For the FIR-based controllers (SLS, IOP) the closed-loop
        maps are FIR, so every closed-loop pole is at 0, and the full
        realization (``T n`` states or more) is usually nilpotent too: its
        poles are the zeros of ``det(z Phi_x(z))`` (``det X(z)`` for IOP), which
        the optimal designs tend to place at 0. The eigenvalues *computed* from
        a nilpotent matrix are not 0, though: rounding errors of size ``eps``
        move the eigenvalues of a nilpotent (Jordan) block of size ``k`` by about
        ``eps^(1/k)`` (times a norm of ``A``). Here ``k`` is the nilpotency
        index, about the horizon ``T`` (the realization is ``n`` interleaved
        shift chains of length ``T``): ``eps^(1/T)`` is 0.16 for ``T = 20``,
        0.64 for ``T = 80`` and 0.74 for ``T = 120``. Computed poles spread over
        a circle of such a radius are that rounding, not slow dynamics; check
        nilpotency with ``numpy.linalg.norm(numpy.linalg.matrix_power(A, A.shape[0]))``
        instead. A reduced realization (``order=``) is small and its computed
        poles are accurate: they are those of the reduced controller, a
        balanced approximation, and differ from the full one's.

        Examples
        --------
        The H2 state-feedback design of a chain is the LQR gain up to 1e-11: its
        114-state realization reduces to a static gain.

        >>> import numpy as np
        >>> from slspy.sls import SLS, H2
        >>> from slspy.systems import chain
        >>> controller = (SLS(horizon=20) + H2()).synthesize(chain(6))
        >>> full = controller.to_statespace()
        >>> small = controller.to_statespace(tol=1e-9)
        >>> full.n_states, small.n_states, bool(small.reduction.error_bound <= 1e-9)
        (114, 0, True)
        >>> bool(np.linalg.norm(np.linalg.matrix_power(full.A, full.n_states)) < 1e-12)  # nilpotent: poles at 0
        True
        """
        raise NotSupportedError(f"{type(self).__name__} has no state-space realization.")

    # ------------------------------------------------------------------ persistence

    def _init_arguments(self) -> dict[str, Any]:
        """The keyword arguments that rebuild this controller (the built-ins override it)."""
        raise NotSupportedError(f"{type(self).__name__} cannot be saved to an slspy file; pickle it instead.")

    @classmethod
    def _from_arguments(cls, arguments: dict[str, Any]) -> ControllerModel:
        """Rebuild from :meth:`_init_arguments` read back from a file (arrays must be float)."""
        for name, value in arguments.items():
            if isinstance(value, np.ndarray) and value.dtype.kind != "f":
                raise DataFileError(f"the {cls.__name__} argument {name} has dtype {value.dtype}, expected float.")
        try:
            return cls(**arguments)
        except SLSpyError as exc:  # first: the typed errors also derive from TypeError or ValueError
            raise DataFileError(
                f"the {cls.__name__} record does not make a valid controller ({str(exc).rstrip('.')})"
            ) from None
        except TypeError as exc:
            raise DataFileError(f"the {cls.__name__} record has wrong arguments ({exc})") from None

    def save(self, path: str | os.PathLike) -> str:
        """Write this controller to an slspy ``.npz`` file (``.npz`` appended if missing); return the path written.

        Stores the constructor arguments (the design, not the run-time state:
        a loaded controller starts reset). Sparse maps stay sparse. The write
        is atomic; a bad path raises :class:`~slspy.OutputPathError` before
        anything is written. Only the built-in controllers can be saved
        (:class:`~slspy.NotSupportedError` otherwise).

        Examples
        --------
        >>> import os, tempfile
        >>> import slspy
        >>> controller = slspy.StaticController([[1.0, -0.5]])
        >>> path = controller.save(os.path.join(tempfile.mkdtemp(), "k"))
        >>> slspy.StaticController.load(path).K
        array([[ 1. , -0.5]])
        """
        from slspy._io.codec import write_file

        return write_file(path, kind=type(self).__name__, content=self, what="controller")

    @classmethod
    def load(cls, path: str | os.PathLike) -> ControllerModel:
        """Read a controller written by :meth:`save`; ``.npz`` is appended if missing.

        ``ControllerModel.load`` reads any built-in controller; a subclass
        reads only its own kind (``StaticController.load`` refuses an IOP
        controller file). A damaged, foreign or wrong-kind file raises
        :class:`~slspy.exceptions.DataFileError`.
        """
        from slspy._io.codec import read_file
        from slspy._io.registry import controller_classes

        classes = controller_classes()
        accepted = tuple(k for k, c in classes.items() if issubclass(c, cls))
        _, controller = read_file(path, kinds=accepted, expected=f"a {cls.__name__}")
        if not isinstance(controller, cls):
            raise DataFileError(f"{os.fspath(path)!r} does not hold a {cls.__name__}.")
        return controller

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        for name in self._readonly_attributes:
            _mark_readonly(self.__dict__.get(name))

    def to_control(
        self, *, dt: Any = None, system: Any = None, max_bytes: float | None = None, order: int | None = None,
        tol: float | None = None,
    ):
        """``K(z)`` as a python-control ``StateSpace`` from ``y`` to ``u`` (needs ``pip install 'slspy[control]'``).

        Sign: slspy applies ``u = K y``; in python-control that is positive
        feedback, so the loop with the plant ``P`` (from ``u`` to ``y``) is
        ``control.feedback(P, K, sign=+1)``.
        Its inputs are named ``y[i]`` and its outputs ``u[i]``, the names of
        :meth:`slspy.LTISystem.to_control`, so ``control.interconnect`` can
        also connect the two by name.

        Parameters
        ----------
        dt : float or True, optional
            Sampling time of the result. By default the ``dt`` of ``system`` when
            given (:attr:`slspy.LTISystem.dt`), else the controller's own
            :attr:`sampling_time` (the plant's ``dt`` when a synthesis made it),
            else ``True`` (discrete, unspecified).
        system : SystemModel, optional
            The plant the controller is meant for: its sampling time is used and
            its dimensions are checked against the controller's.
        max_bytes : float, optional
            Memory allowed for the realization (default: what the machine has
            available now); a larger realization raises :class:`~slspy.ResourceLimitError`
            before anything is allocated.
        order, tol : optional
            Export a balanced truncation instead of the full realization (see
            :meth:`to_statespace`, whose result reports the Hankel singular values
            and the error bound; ``to_statespace(order=r).to_control()`` gives
            both). The full realization of an FIR controller has ``T n`` states
            or more, and its computed poles are spread by rounding (see the Notes
            of :meth:`to_statespace`).

        Examples
        --------
        >>> import control
        >>> from slspy import LQR
        >>> from slspy.systems import chain
        >>> plant = chain(4)
        >>> K = LQR().synthesize(plant).to_control()
        >>> loop = control.feedback(control.ss(plant.A, plant.B2, plant.C2, plant.D22, dt=True), K, sign=+1)
        >>> bool(max(abs(loop.poles())) < 1)
        True
        """
        if system is not None:
            for mine, theirs, label in (("n_measurements", "n_outputs", "measurements"),
                                        ("n_controls", "n_inputs", "controls")):
                have, want = getattr(self, mine), getattr(system, theirs, None)
                if want is not None and have != want:
                    raise DimensionError(
                        f"the controller has {have} {label} but the system has {want} ({theirs}); "
                        "pass the plant the controller was designed for."
                    )
            if dt is None:
                dt = getattr(system, "dt", None)
        if dt is None:
            dt = getattr(self, "sampling_time", None)
        options = {} if max_bytes is None else {"max_bytes": max_bytes}
        if order is not None or tol is not None:
            options.update(order=order, tol=tol)
        return self.to_statespace(**options).to_control(dt=dt)


def _check_realization_memory(
    owner: Any, *, n_states: int, n_in: int, n_out: int, copies: int, per_tap: int, max_bytes: float | None
) -> None:
    """Refuse, before allocating, a dense realization with ``n_states`` states that would not fit.

    The estimate is ``8 (copies k^2 + 3 k (n_in + n_out) + n_in n_out)`` bytes for
    ``k = n_states``: the dense state matrix and the temporaries of its
    assembly (``copies`` of ``k x k``), plus the input and output matrices.
    ``per_tap`` is the number of realization states per FIR coefficient, used
    to say which horizon would fit.
    """
    k = int(n_states)
    needed = 8.0 * (copies * k * k + 3.0 * k * (n_in + n_out) + n_in * n_out)
    limit = _validation.available_memory() if max_bytes is None else as_positive_float(max_bytes, "max_bytes")
    if needed <= limit:
        return
    # largest k with 8 (copies k^2 + 3 (n_in + n_out) k + n_in n_out) <= limit
    a, b, c = copies, 3.0 * (n_in + n_out), n_in * n_out - limit / 8.0
    fit = int(max(0.0, (-b + math.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a))) if c < 0 else 0
    taps = fit // per_tap if per_tap else 0
    check_memory(
        needed,
        f"a dense state-space realization of {type(owner).__name__} ({k} states, {n_in} inputs, {n_out} outputs)",
        limit=limit,
        advice=(
            f"At most {fit} realization states fit ({taps} FIR coefficients of this controller's size). Simulate "
            "the controller itself instead (Simulator runs its FIR recursion, which stores only the maps' "
            "non-zeros), use a shorter horizon or a smaller plant, or pass max_bytes= if that memory really "
            "is there."
        ),
    )


def _mark_readonly(value: Any) -> None:
    from slspy.fir import SparseFIRMap

    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif isinstance(value, SparseFIRMap):
        for tap in value.taps:
            for part in (tap.data, tap.indices, tap.indptr):
                part.flags.writeable = False


register_controller_base(ControllerModel)
