"""Controllers that leave Python: per-node (distributed) implementations of localized designs."""
