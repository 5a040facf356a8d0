import os
import sys

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
sys.path.insert(0, os.path.dirname(__file__))


def pytest_configure(config):
    """With pytest-xdist (``-n``), each worker's BLAS/OpenMP pools get one thread.

    Several workers each running OpenBLAS with one thread per core oversubscribe the machine, and OpenBLAS's
    spinning threads then make small dense factorizations ten times slower. The variables are set in the
    controller before it starts the workers, which inherit them (a test that needs another thread count sets
    its own in the subprocess it starts); a value the user set is kept.
    """
    if getattr(config.option, "numprocesses", None) and "PYTEST_XDIST_WORKER" not in os.environ:
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, "1")


@pytest.fixture
def nothing_printed(capsys):
    """A test marked ``@pytest.mark.usefixtures("nothing_printed")`` fails when the library printed anything."""
    yield
    out, err = capsys.readouterr()
    assert out == "" and err == "", f"the library printed: {out!r} {err!r}"
