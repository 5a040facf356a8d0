"""The kind registry under threads: the first files a fresh process reads, from several threads at once.

Each thread loads a controller file (whose module the process has not imported: the first load imports it and
registers its kind) while the others do the same; every thread must get the controller that was saved.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys

import numpy as np

import slspy
from slspy.controllers.sls import SLSStateFeedbackController


def test_threads_loading_their_first_files_at_once_all_get_the_saved_controller(tmp_path):
    phi_x = np.stack([np.zeros((2, 2)), np.eye(2), 0.3 * np.eye(2)])
    phi_u = np.stack([np.zeros((2, 2)), -0.5 * np.eye(2), 0.1 * np.eye(2)])
    path = SLSStateFeedbackController(phi_x=phi_x, phi_u=phi_u).save(tmp_path / "sls")
    code = "\n".join([
        "import sys, threading, numpy as np, slspy",
        "start, out, errors = threading.Barrier(8), [None] * 8, []",
        "def load(i):",
        "    start.wait()",
        "    try:",
        f"        out[i] = slspy.ControllerModel.load({str(path)!r})",
        "    except Exception as exc:",
        "        errors.append(repr(exc))",
        "threads = [threading.Thread(target=load, args=(i,)) for i in range(8)]",
        "[t.start() for t in threads]; [t.join() for t in threads]",
        "print(len(errors), sorted({type(k).__name__ for k in out if k is not None}), errors[:1])",
        "np.save(sys.stdout.buffer, np.stack([np.concatenate([k.phi_x.ravel(), k.phi_u.ravel()]) for k in out]))",
    ])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(os.path.dirname(slspy.__file__)),
                                         *filter(None, [env.get("PYTHONPATH")])])
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, check=True, env=env, timeout=120)
    first, _, rest = done.stdout.partition(b"\n")
    assert first.decode().startswith("0 ['SLSStateFeedbackController']"), first.decode() + done.stderr.decode()
    values = np.load(io.BytesIO(rest))
    expected = np.concatenate([phi_x.ravel(), phi_u.ravel()])
    for row in values:
        np.testing.assert_array_equal(row, expected)
