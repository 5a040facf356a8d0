"""Forwarding module: :mod:`slspy.synthesis.sls.hinf.bracket` (kept while ``slspy.sls._WORKFLOWS`` names it)."""

from slspy.synthesis.sls.hinf.bracket import HInfBracket, hinf_bracket

__all__ = ["HInfBracket", "hinf_bracket"]
