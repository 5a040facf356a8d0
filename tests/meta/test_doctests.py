"""The examples in the docstrings run and print what they say (found stale once: ``fir_hinf_peaks``'s)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import slspy

MODULES = sorted(info.name for info in pkgutil.walk_packages(slspy.__path__, prefix="slspy."))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False,
                             report=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} docstring examples of {name} failed"
