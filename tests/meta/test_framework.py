"""The paper's Fig. 1 in code, and the public names of slspy.sls (the import order: tests/meta/test_layering.py)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as la

import slspy
from slspy.controllers import StaticController
from slspy.exceptions import NotSupportedError
from slspy.synthesis import SynthesisAlgorithm
from slspy.systems import LTISystem, chain


class MyAlgorithm(SynthesisAlgorithm):
    """A scaled LQR: ``Q = state_weight * C1'C1``, ``R = input_weight * D12'D12``.

    Hooks for subclasses: :meth:`weights` and :meth:`gain`.
    """

    def __init__(self, *, state_weight: float = 1.0, input_weight: float = 1.0) -> None:
        self.state_weight = state_weight
        self.input_weight = input_weight

    def check_system(self, system) -> None:
        super().check_system(system)
        if not isinstance(system, LTISystem) or not system.state_feedback:
            raise NotSupportedError("MyAlgorithm needs a state-feedback LTISystem.")

    def weights(self, system: LTISystem):
        C1, D12 = system.dense("C1"), system.dense("D12")
        return self.state_weight * C1.T @ C1, self.input_weight * D12.T @ D12

    def gain(self, A, B, Q, R):
        P = la.solve_discrete_are(A, B, Q, R)
        return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)

    def design(self, system: LTISystem) -> StaticController:
        Q, R = self.weights(system)
        return StaticController(self.gain(system.dense("A"), system.dense("B2"), Q, R))


class TheirAlgorithm(MyAlgorithm):
    """Built on MyAlgorithm: only the weights hook changes (the centre node counts 10x)."""

    def weights(self, system: LTISystem):
        Q, R = super().weights(system)
        Q = Q.copy()
        Q[5, 5] *= 10.0
        return Q, R


def reference_gain(Q, R):
    A = 0.3 * np.eye(10) + 0.1 * (np.eye(10, k=1) + np.eye(10, k=-1))
    A[0, 0] = A[-1, -1] = 0.4
    P = la.solve_discrete_are(A, np.eye(10), Q, R)
    return -np.linalg.solve(R + P, P @ A)


def test_fig1_customization_by_inheritance():
    system = chain()
    before = {k: np.array(system.dense(k)) for k in ("A", "B2", "C1", "D12")}
    cheap, expensive = MyAlgorithm(input_weight=0.1), MyAlgorithm(input_weight=10.0)
    theirs = TheirAlgorithm(input_weight=0.1)
    controllers = [alg.synthesize(system) for alg in (cheap, expensive, theirs)]
    assert {type(k) for k in controllers} == {StaticController}
    eye = np.eye(10)
    Q_their = eye.copy()
    Q_their[5, 5] = 10.0
    refs = [reference_gain(eye, 0.1 * eye), reference_gain(eye, 10.0 * eye), reference_gain(Q_their, 0.1 * eye)]
    for k, ref in zip(controllers, refs):
        np.testing.assert_allclose(k.K, ref, rtol=1e-10, atol=1e-12)
    assert not np.allclose(controllers[0].K, controllers[1].K)
    assert not np.allclose(controllers[0].K, controllers[2].K)
    for k, v in before.items():  # one system instance, shared and untouched
        np.testing.assert_array_equal(system.dense(k), v)
    # the default weights agree with the built-in LQR
    np.testing.assert_allclose(MyAlgorithm().synthesize(system).K, slspy.LQR().synthesize(system).K, atol=1e-12)


def test_check_system_hook_is_inherited():
    output_feedback = LTISystem(A=np.eye(2) * 0.5, B2=np.eye(2), C1=np.eye(2), C2=np.eye(2), state_feedback=False)
    with pytest.raises(NotSupportedError, match="state-feedback"):
        TheirAlgorithm().synthesize(output_feedback)


# The import graph and the layering rules: tests/meta/test_layering.py.


def test_the_toolbox_workflows_exported_by_slspy_sls_are_each_modules_all():
    """slspy.sls names its workflow exports without importing them (import slspy stays fast): the names must be
    exactly each module's __all__, and each must resolve to that module's object."""
    import importlib

    import slspy.sls as public

    for module, names in public._WORKFLOWS.items():
        impl = importlib.import_module(f"slspy.synthesis.sls.{module}")
        assert sorted(names) == sorted(impl.__all__), module
        for name in names:
            assert getattr(public, name) is getattr(impl, name)
    with pytest.raises(AttributeError):
        public.no_such_workflow  # noqa: B018
