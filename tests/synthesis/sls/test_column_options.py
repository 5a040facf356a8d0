"""The column paths' tunables (ColumnOptions) given to SLS: they change the storage, never the numbers."""

import numpy as np
import pytest

import slspy
from slspy.exceptions import InvalidValueError
from slspy.fir import SparseFIRMap
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.sls.columns import ColumnOptions


def test_dense_maps_threshold_comes_from_the_algorithm():
    system = slspy.systems.chain(12)
    dense = (SLS(horizon=8) + H2() + Locality(d=2)).solve(system)
    sparse = (SLS(horizon=8, column_options=ColumnOptions(dense_maps_max_states=0)) + H2()
              + Locality(d=2)).solve(system)
    assert sparse.info["path"] == dense.info["path"] == "direct-columns"
    assert isinstance(sparse.maps["x"], SparseFIRMap) and not isinstance(dense.maps["x"], SparseFIRMap)
    for name in ("x", "u"):
        assert np.array_equal(sparse.maps[name].toarray(), dense.maps[name])
    assert sparse.objective_value == dense.objective_value


def test_column_options_survive_clone_and_composition():
    options = ColumnOptions(dense_maps_max_states=5)
    algorithm = SLS(horizon=4, column_options=options) + H2()
    assert algorithm.column_options is options
    assert algorithm.clone().column_options is options
    assert algorithm.get_params()["column_options"] is options


def test_column_options_must_be_column_options():
    with pytest.raises(InvalidValueError, match="ColumnOptions"):
        SLS(horizon=4, column_options={"dense_maps_max_states": 0})
