"""Every script in examples/ runs headless (Agg backend, a temporary folder)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

#: the parts that examples/toolbox_examples.py runs (as scripts here only through it)
_PARTS = {"toolbox_refinement.py", "toolbox_dphi_rfd.py", "toolbox_two_blend.py", "toolbox_iir.py",
          "toolbox_hinf.py"}
EXAMPLES = sorted(p for p in (Path(__file__).resolve().parents[2] / "examples").glob("*.py") if p.name not in _PARTS)


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs_headless(script, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(script), str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    if script.name == "toolbox_examples.py":  # the JSON contract: every part present, the same as printed
        import json

        written = json.loads((tmp_path / "toolbox_examples.json").read_text())
        assert {"refinement", "robust_dphi", "rfd", "two_blend", "iir_h2", "hinf_local_50"} <= set(written)
        assert json.loads(proc.stdout) == written


def test_customization_adds_a_binding_constraint():
    sys.path.insert(0, str(EXAMPLES[0].parent))
    try:
        import customization
    finally:
        sys.path.pop(0)
    report = customization.main()
    assert report["original"]["controller"] == report["theirs"]["controller"]  # the controller class is reused
    assert report["theirs"]["max_abs_phi_u"] <= 0.1 + 1e-6 < report["original"]["max_abs_phi_u"]
    assert report["theirs"]["h2_value"] >= report["original"]["h2_value"]


def test_paper_demo_files_and_table(tmp_path):
    from slspy.demo_paper import paper_cases, paper_table

    names = [c.name for c in paper_cases()]
    assert names == ["paper_setup", "paper_iop", "paper_lqg_noiseless", "paper_lqg_noisy"]
    table = paper_table(horizon=30)
    assert table["iop_vs_lqr_max_abs_difference"] < 1e-6
    costs = table["costs"]
    assert costs["IOP"]["no measurement noise"] <= costs["LQG (SLS)"]["no measurement noise"]
    assert costs["LQG (SLS)"]["measurement noise"] <= costs["LQR"]["measurement noise"]


def test_writing_components_page_runs():
    import re

    page = (Path(__file__).resolve().parents[2] / "docs" / "writing_components.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", page, flags=re.S)
    assert len(blocks) >= 6
    namespace: dict = {}
    exec(compile("\n".join(blocks), "writing_components.md", "exec"), namespace)
