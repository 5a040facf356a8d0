"""Saving and loading MPC controllers: the SLSMPC configuration round-trips and the loaded controller acts alike."""

from __future__ import annotations

import os

import numpy as np
import pytest
import scipy.sparse as sp

import slspy
from slspy.mpc import (
    SLSMPC,
    LinearConstraint,
    LocallyBoundedDisturbance,
    MPCController,
    PolytopicDisturbance,
    TerminalSet,
)
from slspy.mpc.plants import pendulum_chain
from slspy.noise import UniformNoise
from slspy.persistence import file_info, load


def _double_integrator():
    return slspy.LTISystem(A=[[1.0, 0.1], [0.0, 1.0]], B1=np.eye(2), B2=[[0.0], [0.1]], dt=0.1)


@pytest.fixture(scope="module")
def centralized():
    """Every centralized ingredient: weights, both constraint lists, a polytope, soft rows, Clarabel options, and a
    robust terminal set with its gauge cost."""
    plant = _double_integrator()
    state = [LinearConstraint(np.eye(2), lower=-2.0, upper=2.0), LinearConstraint([[1.0, 1.0]], upper=3.0)]
    inputs = [LinearConstraint([[1.0]], lower=-1.0, upper=1.0)]
    dist = PolytopicDisturbance(np.eye(2), lower=-0.01, upper=0.01)
    terminal = TerminalSet.maximal(plant.A, plant.B2, state_constraints=state, input_constraints=inputs,
                                   disturbance=dist)
    mpc = SLSMPC(plant, horizon=6, Q_sqrt=np.diag([1.0, 0.5]), R_sqrt=[[0.3]], state_constraints=state,
                 input_constraints=inputs, disturbance=dist, soft_constraints=True, penalty=1e3,
                 solver_options={"tol_gap_abs": 1e-9}, terminal_set=terminal, terminal_cost=2.0)
    return plant, mpc.controller()


@pytest.fixture(scope="module")
def distributed():
    """DLMPC (ADMM) on a sparse chain with a locally bounded disturbance and ADMM options."""
    plant = slspy.systems.chain(n=4)
    mpc = SLSMPC(plant, horizon=5, locality=2, method="admm", R_sqrt=sp.diags([1.0, 2.0, 1.0, 2.0]),
                 state_constraints=[LinearConstraint(sp.identity(4, format="csr"), lower=-2, upper=2)],
                 disturbance=LocallyBoundedDisturbance(sigma=0.01),
                 admm_options={"rho": 2.0, "max_iterations": 3000, "tolerance": 1e-6, "executor": "serial"})
    return plant, mpc.controller()


def _states(n, count=3):
    return np.random.default_rng(5).uniform(-1.0, 1.0, (count, n))


@pytest.mark.parametrize("which", ["centralized", "distributed"])
def test_a_loaded_mpc_controller_gives_the_same_input_for_the_same_state(which, request, tmp_path):
    """The original controller's u(0) is the reference: the loaded one (rebuilt from the file, with a newly
    compiled engine) gives the same bits for each state; every loader reads the file."""
    plant, controller = request.getfixturevalue(which)
    path = controller.save(tmp_path / which)
    assert file_info(path)["kind"] == "MPCController"
    loaded = [MPCController.load(path), slspy.ControllerModel.load(path), load(path)]
    for back in loaded:
        assert type(back) is MPCController and back is not controller and back.step_count == 0
        assert back.mpc._engine is None and back._engine is not controller._engine  # a new engine
    for k, x in enumerate(_states(plant.n_states)):
        u = controller.output(x)
        for back in loaded if k == 0 else loaded[:1]:
            np.testing.assert_array_equal(back.output(x), u)


@pytest.mark.parametrize("which", ["centralized", "distributed"])
def test_the_saved_configuration_is_the_slsmpc_one(which, request, tmp_path):
    """Plant, horizon, locality, weights, constraints, disturbance, method, options and terminal set come back
    equal (arrays bit for bit)."""
    _, controller = request.getfixturevalue(which)
    a, b = controller.mpc, MPCController.load(controller.save(tmp_path / "c")).mpc

    def dense(m):
        return m.toarray() if sp.issparse(m) else np.asarray(m)

    for name in ("horizon", "locality", "method", "soft_constraints", "penalty", "solver_options", "admm_options",
                 "terminal_cost"):
        assert getattr(b, name) == getattr(a, name), name
    for name in ("A", "B2", "Q_sqrt", "R_sqrt"):
        np.testing.assert_array_equal(dense(getattr(b, name)), dense(getattr(a, name)))
    for name, matrix in a.system.matrices().items():
        np.testing.assert_array_equal(dense(b.system.matrices()[name]), dense(matrix))
    assert (b.system.dt, b.system.state_feedback) == (a.system.dt, a.system.state_feedback)
    for mine, theirs in zip(a.state_constraints + a.input_constraints, b.state_constraints + b.input_constraints):
        np.testing.assert_array_equal(dense(theirs.K), dense(mine.K))
        np.testing.assert_array_equal(theirs.lower, mine.lower)
        np.testing.assert_array_equal(theirs.upper, mine.upper)
    assert type(b.disturbance) is type(a.disturbance)
    assert vars(b.disturbance).keys() == vars(a.disturbance).keys()
    for name, value in vars(a.disturbance).items():
        np.testing.assert_array_equal(dense(getattr(b.disturbance, name)), dense(value))
    if a.terminal_set is None:
        assert b.terminal_set is None
    else:
        for name in ("F", "f", "A_cl", "K"):
            np.testing.assert_array_equal(getattr(b.terminal_set, name), getattr(a.terminal_set, name))
        assert type(b.terminal_set.disturbance) is type(a.terminal_set.disturbance)


def test_a_loaded_mpc_controller_reproduces_the_closed_loop(centralized, tmp_path):
    """A Simulator run with the loaded controller equals the run with the original, bit for bit."""
    plant, controller = centralized
    back = slspy.ControllerModel.load(controller.save(tmp_path / "loop"))

    def run(k):
        noise = UniformNoise(plant.n_disturbances, bound=0.01, rng=4)
        return slspy.Simulator(system=plant.with_matrices(x0=[0.8, -0.2]), controller=k, noise=noise,
                               horizon=6).run()

    first, second = run(controller), run(back)
    for name in "xyzuw":
        assert getattr(first, name).tobytes() == getattr(second, name).tobytes()


def test_what_cannot_be_saved_is_refused_before_a_file_exists(tmp_path):
    """A disturbance class without a codec (here a subclass, which may hold more state) and an ADMM executor object
    are refused by save() with a typed error naming them; nothing is written."""
    from slspy.synthesis.core.executors import SerialExecutor

    class Tighter(PolytopicDisturbance):
        pass

    plant = _double_integrator()
    odd = SLSMPC(plant, horizon=4, disturbance=Tighter(np.eye(2), lower=-0.1, upper=0.1)).controller()
    with pytest.raises(slspy.InvalidValueError, match=r"\.disturbance is a Tighter.*register_object"):
        odd.save(tmp_path / "odd")
    chain = slspy.systems.chain(n=3)
    pooled = SLSMPC(chain, horizon=4, locality=2, method="admm",
                    admm_options={"executor": SerialExecutor()}).controller()
    with pytest.raises(slspy.InvalidValueError, match=r"admm_options\['executor'\] is a SerialExecutor"):
        pooled.save(tmp_path / "pooled")
    assert os.listdir(tmp_path) == []


def test_a_damaged_mpc_configuration_is_a_data_file_error(centralized, tmp_path):
    """A record whose SLSMPC arguments do not make a valid controller (horizon 1) is damaged, not a crash."""
    import json
    import zipfile

    _, controller = centralized
    path = controller.save(tmp_path / "c")
    with zipfile.ZipFile(path) as archive, archive.open("slspy_metadata.npy") as stream:
        meta = json.loads(str(np.lib.format.read_array(stream)))
    fields = meta["content"]["$controller"]["arguments"]["mpc"]["$object"]["fields"]
    fields["horizon"] = 1
    with np.load(path) as data:
        members = {k: data[k] for k in data.files if k != "slspy_metadata"}
    np.savez(tmp_path / "bad.npz", **members, slspy_metadata=np.array(json.dumps(meta)))
    with pytest.raises(slspy.DataFileError, match="horizon"):
        MPCController.load(tmp_path / "bad.npz")


# -- pickling and copying ----------------------------------------------------------------------------------------------


def _box(n, bound):
    return [LinearConstraint(np.eye(n), lower=-bound, upper=bound)]


@pytest.mark.parametrize("method", ["centralized", "admm"])
def test_mpc_and_controller_can_be_pickled_and_copied(method):
    """pickle.dumps(SLSMPC(...)) raised TypeError ("cannot pickle '_thread.lock'"), also copy.deepcopy; a solved
    one "Can't pickle local object". The compiled engine is rebuilt; a copied controller continues the run exactly
    like the original."""
    import copy
    import pickle

    plant = pendulum_chain(3, sparse=False)
    n = plant.A.shape[0]
    mpc = SLSMPC(plant, horizon=5, locality=2, method=method, state_constraints=_box(n, 1.0))
    ys = [np.full(n, 0.2), np.linspace(-0.3, 0.3, n), np.full(n, -0.1)]
    first = mpc.solve(ys[0])
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(mpc)).solve(ys[0]).u, first.u)
    controller = mpc.controller()
    controller.update(ys[0], controller.output(ys[0]))
    copies = [pickle.loads(pickle.dumps(controller)), copy.deepcopy(controller)]
    for y in ys[1:]:
        u = controller.output(y)
        controller.update(y, u)
        for other in copies:
            np.testing.assert_array_equal(other.output(y), u)
            other.update(y, u)
    assert all(len(c.results) == 3 for c in copies)
