"""The paper's Section V end to end: IOP, LQR and output-feedback LQG on the 10-node chain.

Writes the heat maps and the comparison table into a folder (default: a
temporary one) -- the same files as ``slspy demo --out DIR``.

Run: ``python examples/paper_examples.py [OUT_DIR]``
"""

from __future__ import annotations

import sys
import tempfile

from slspy.cli import run_demo
from slspy.demo_paper import paper_cases, paper_markdown, paper_table


def main(out: str) -> dict:
    run_demo(out, horizon=30, cases=paper_cases())
    return paper_table(horizon=30)


if __name__ == "__main__":
    folder = sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp(prefix="slspy-paper-")
    table = main(folder)
    print(paper_markdown(table))
    print(f"figures in {folder}")
