"""What the machine can give a solve: available memory, and how to say sizes.

The implementation lives in :mod:`slspy._validation` (below every layer, so the
controllers and the simulator use the same reading); this module keeps the
solve paths' import.
"""

from __future__ import annotations

from slspy._validation import available_memory, format_bytes

__all__ = ["available_memory", "format_bytes"]
