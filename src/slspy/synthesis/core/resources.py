"""What the machine can give a solve: available memory, and how to say sizes.

The helpers live in :mod:`slspy._resources` (below every layer, so the simulator
uses them too); this module keeps the old import path.
"""

from __future__ import annotations

from slspy._resources import available_memory, format_bytes

__all__ = ["available_memory", "format_bytes"]
