"""The `slspy` command, in-process and as the installed console script."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
import scipy.linalg as la

import slspy  # noqa: E402
from slspy.cli import DemoCase, demo_cases, main


def reference_summary(T: int) -> dict:
    """LQR on the paper's chain with w[0] = 10 e_5, by hand."""
    n = 10
    A = 0.3 * np.eye(n) + 0.1 * (np.eye(n, k=1) + np.eye(n, k=-1))
    A[0, 0] = A[-1, -1] = 0.4
    eye = np.eye(n)
    P = la.solve_discrete_are(A, eye, eye, eye)
    K = -np.linalg.solve(eye + P, P @ A)
    x = np.zeros(n)
    cost, peak_x, peak_u = 0.0, 0.0, 0.0
    for t in range(T):
        u = K @ x
        cost += x @ x + u @ u
        peak_x, peak_u = max(peak_x, np.abs(x).max()), max(peak_u, np.abs(u).max())
        x = A @ x + u + (10.0 * eye[5] if t == 0 else 0.0)
    return {"cost": cost, "peak_abs_x": peak_x, "peak_abs_u": peak_u}


def check_output(out: Path, T: int) -> None:
    assert {"summary.json", "summary.md", "heatmap_lqr.png"} <= set(os.listdir(out))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["horizon"] == T
    (row,) = [r for r in summary["cases"] if r["name"] == "lqr"]
    ref = reference_summary(T)
    for key, value in ref.items():
        assert row[key] == pytest.approx(value, rel=1e-12), key
    assert row["controller"] == "LQR"
    img = mpimg.imread(out / row["heatmap"])
    assert img.shape[0] > 100 and img.shape[1] > 100
    md = (out / "summary.md").read_text()
    assert "| lqr | LQR |" in md and f"{ref['cost']:.10g}" in md
    assert not [p for p in os.listdir(out) if p.startswith(".slspy-")]


def test_demo_in_process(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    check_output(out, 30)
    assert "lqr: cost" in capsys.readouterr().out


def test_demo_horizon_option(tmp_path):
    out = tmp_path / "short"
    assert main(["demo", "--out", str(out), "--horizon", "5"]) == 0
    check_output(out, 5)


def test_help_and_bad_arguments(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    assert "demo" in capsys.readouterr().out
    for argv in (["demo", "--horizon", "-3"], ["demo", "--horizon", "x"], ["frobnicate"], ["demo", "--bogus"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        assert "error" in capsys.readouterr().err
    assert main([]) == 0  # no command: usage


def test_cases_are_extensible():
    cases = demo_cases()
    assert all(isinstance(c, DemoCase) for c in cases) and cases[0].name == "lqr"
    assert cases[0].noise.index == 5 and cases[0].noise.magnitude == 10.0


def test_console_script(tmp_path):
    script = shutil.which("slspy", path=os.path.dirname(sys.executable)) or shutil.which("slspy")
    if script is None:
        pytest.skip("the slspy console script is not installed")
    out = tmp_path / "cli"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([script, "demo", "--out", str(out)], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    check_output(out, 30)
    bad = subprocess.run([script, "demo", "--horizon", "0"], capture_output=True, text=True, timeout=60, env=env)
    assert bad.returncode == 2 and "positive integer" in bad.stderr


def test_python_dash_m_slspy_is_the_command_line():
    """``python -m slspy --version`` failed ("No module named slspy.__main__"); it must behave as the script.

    The version printed is the one of the package pyproject.toml declares, and a bad command exits with 2.
    """
    import tomllib

    declared = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())["project"]["version"]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-m", "slspy", "--version"], capture_output=True, text=True, timeout=60,
                          env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"slspy {declared}"
    bad = subprocess.run([sys.executable, "-m", "slspy", "frobnicate"], capture_output=True, text=True, timeout=60,
                         env=env)
    assert bad.returncode == 2 and "invalid choice" in bad.stderr


# -- refused horizons, bad output folders, version and help ------------------------------------------------------------


def test_demo_with_a_refused_horizon_leaves_no_folder(tmp_path, capsys):
    """Reproduction: ``slspy demo --out new --horizon 99999999999999`` printed the ResourceLimitError and exited 1,
    but left an empty folder ``new`` behind (it was created before anything was computed).
    """
    out = tmp_path / "new"
    assert main(["demo", "--out", str(out), "--horizon", "99999999999999"]) == 1
    assert "longest horizon that fits" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("kind", ["empty", "file", "below a file"])
def test_demo_out_that_cannot_be_a_folder_is_a_clear_error(tmp_path, capsys, kind):
    """Reproduction: ``slspy demo --out ''`` said ``[Errno 2] No such file or directory: ''`` and ``slspy demo
    --out afile`` said ``[Errno 17] File exists: 'afile'``, both after the syntheses had run.
    """
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    out = {"empty": "", "file": str(afile), "below a file": str(afile / "sub")}[kind]
    assert main(["demo", "--out", out]) == 1
    err = capsys.readouterr().err
    assert err.startswith("slspy demo: error: ") and "Errno" not in err
    assert ("empty" in err) if kind == "empty" else ("is a file" in err)
    assert afile.read_text() == "keep me" and os.listdir(tmp_path) == ["afile"]


def test_version_and_help_list_what_exists(capsys):
    """Not a defect: ``--version`` prints the package version; ``--help`` names exactly the commands argparse knows."""
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"slspy {slspy.__version__}"
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert re.findall(r"^    (\w+)\s", text, re.M) == ["demo"]
