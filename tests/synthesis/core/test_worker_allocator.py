"""The process pool's workers keep freed memory for the next chunk (glibc ``mallopt``), instead of mapping and
unmapping every large temporary anew; elsewhere the tuning is a no-op that never raises."""

import ctypes.util
import subprocess
import sys

import pytest

from slspy.synthesis.core import executors

# faults of a chunk-like allocation pattern: 400 arrays of 128 KB to 4 MB, a few alive at a time
_CODE = """
import resource, sys
import numpy as np
from slspy.synthesis.core.executors import _tune_allocator
if sys.argv[1] == "tuned":
    _tune_allocator()
sizes = np.random.default_rng(0).integers(2**14, 2**19, 400)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
keep = []
for size in sizes:
    keep.append(np.ones(int(size)))
    if len(keep) > 3:
        keep.pop(0)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode):
    out = subprocess.run([sys.executable, "-c", _CODE, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_tuned_worker_reuses_freed_memory():
    default, tuned = _faults("default"), _faults("tuned")  # the reference: the same pattern untuned
    assert tuned < default / 4


def test_tuning_without_glibc_is_a_no_op(monkeypatch):
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: "/nonexistent/libc-for-test.so")
    executors._tune_allocator()  # no exception, nothing changed
