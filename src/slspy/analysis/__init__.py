"""Closed-loop analysis: the interconnection, norms, stability checks, and (re-exported from
:mod:`slspy.systems.controllability`) controllability.

One concern per module: :mod:`~slspy.analysis.spectral` (the spectral radius and the Schur test of a matrix),
:mod:`~slspy.analysis.norms` (H2 and H-infinity norms of a realization), :mod:`~slspy.analysis.interconnection`
(the closed loop of a plant and a controller), :mod:`~slspy.analysis.stability` (the stability of that loop).
Every public name is importable from :mod:`slspy.analysis` itself.
"""

from __future__ import annotations

from slspy.analysis.interconnection import closed_loop
from slspy.analysis.norms import h2_norm, hinf_norm
from slspy.analysis.spectral import UNIT_CIRCLE_TOL, is_stable, spectral_radius
from slspy.analysis.stability import StabilityReport, check_closed_loop_stability, closed_loop_spectral_radius
from slspy.fir import fir_hinf_norm
from slspy.systems.controllability import deadbeat_index, uncontrollable_modes

__all__ = ["closed_loop", "h2_norm", "hinf_norm", "spectral_radius", "is_stable", "fir_hinf_norm", "UNIT_CIRCLE_TOL",
           "StabilityReport", "closed_loop_spectral_radius", "check_closed_loop_stability", "uncontrollable_modes",
           "deadbeat_index"]
