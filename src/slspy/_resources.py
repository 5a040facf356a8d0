"""What the machine can give a solve or a simulation: available memory, and how to say sizes (private).

Shared by the synthesis core and the simulator, so it sits below both layers.
"""

from __future__ import annotations

import os

__all__ = ["available_memory", "format_bytes"]


def available_memory() -> float:
    """Bytes of memory available to a new allocation now (``MemAvailable``; ``inf`` when unknown)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return float("inf")


def format_bytes(value: float) -> str:
    """``1.5 GiB``-style text for a byte count."""
    if value != value or value == float("inf"):
        return "unlimited"
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if value >= size:
            return f"{value / size:.3g} {unit}"
    return f"{value:.0f} B"
