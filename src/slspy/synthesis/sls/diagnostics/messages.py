"""The sentences of the diagnostics: an equation, a failing ``(equation, tau, i, j)`` row, a mode."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__: list[str] = []


def _describe(eq: int, tau: int, i: int, j: int, T: int, *, state_feedback: bool) -> tuple[str, str, int, int]:
    """``(side, text, index, node)`` of equation ``(eq, tau, i, j)``."""
    if state_feedback:
        x, u, left = "x", "u", True
    else:
        x, u, left = {0: ("xx", "ux", True), 1: ("xy", "uy", True), 2: ("xx", "xy", False),
                      3: ("ux", "uy", False)}[eq]
    if left:
        side, index, node = "column", j, i
        if tau == 0:
            text = (f"Phi_{x}[1] = I" if eq == 0 else f"Phi_{x}[1] = B2 Phi_{u}[0]") + f" at node {node}"
        elif tau == T:
            text = f"A Phi_{x}[{T}] + B2 Phi_{u}[{T}] = 0 (the FIR end) at node {node}"
        else:
            text = f"Phi_{x}[{tau + 1}] = A Phi_{x}[{tau}] + B2 Phi_{u}[{tau}] at node {node}"
        text = f"{text} (column {j})" if not state_feedback else text
    else:
        side, index, node = "row", i, j
        if tau == 0:
            text = (f"Phi_{x}[1] = I" if eq == 2 else f"Phi_{x}[1] = Phi_{u}[0] C2") + f" at node {node}"
        elif tau == T:
            text = f"Phi_{x}[{T}] A + Phi_{u}[{T}] C2 = 0 (the FIR end) at node {node}"
        else:
            text = f"Phi_{x}[{tau + 1}] = Phi_{x}[{tau}] A + Phi_{u}[{tau}] C2 at node {node}"
        text = f"{text} (row {i})"
    return side, text, index, node


def _describe_equation(tau: int, node: Any, x: str, u: str, T: int, *, left: bool) -> str:
    if isinstance(node, tuple):  # several nodes that cannot hold together (each alone can)
        shown = ", ".join(str(k) for k in node[:12]) + (", ..." if len(node) > 12 else "")
        return _describe_equation(tau, shown, x, u, T, left=left).replace(" at node ", " at nodes ") + " together"
    if left:
        if tau == 0:
            return f"Phi_{x}[1] = I at node {node}"
        if tau == T:
            return f"A Phi_{x}[{T}] + B2 Phi_{u}[{T}] = 0 (the FIR end) at node {node}"
        return f"Phi_{x}[{tau + 1}] = A Phi_{x}[{tau}] + B2 Phi_{u}[{tau}] at node {node}"
    if tau == 0:
        return f"Phi_{x}[1] = I at node {node}"
    if tau == T:
        return f"Phi_{x}[{T}] A + Phi_{u}[{T}] C2 = 0 (the FIR end) at node {node}"
    return f"Phi_{x}[{tau + 1}] = Phi_{x}[{tau}] A + Phi_{u}[{tau}] C2 at node {node}"

def _modes_message(modes, what: str, where: str) -> str:
    shown = ", ".join(f"{lam.real:.4g}{lam.imag:+.4g}j" if abs(lam.imag) > 1e-12 else f"{lam.real:.4g}"
                      for lam, _ in modes[:5])
    nodes = sorted({int(k) for _, w in modes[:5] for k in np.flatnonzero(w > 0.5)})[:10]
    return (f"(A, {where}) has {len(modes)} {what} mode(s) not at 0 (eigenvalue(s) {shown}), living mostly on "
            f"state(s) {nodes}: no controller makes the closed loop FIR, for any horizon or locality. "
            f"Add {'actuators' if where == 'B2' else 'sensors'} that reach those states (columns of "
            f"{'B2' if where == 'B2' else 'rows of C2'}).")
