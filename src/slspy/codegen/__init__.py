"""Controllers that leave Python: C code generation and per-node (distributed) implementations.

:func:`to_c` writes ``<name>.h`` and ``<name>.c`` (plain C99) for a controller;
:mod:`slspy.codegen.nodes` splits a localized SLS controller into one
controller per node with its communication plan, and runs them with explicit
message passing. See ``docs/deploying.md`` for the worked examples. Not
imported by ``import slspy``.
"""

from slspy.codegen.c import to_c

__all__ = ["to_c"]
