"""Code generation: slspy's controllers as plain C99 for deployment outside Python.

:func:`to_c` writes ``<name>.h`` and ``<name>.c`` for a controller; see
``docs/deploying.md`` for the worked example (design, generate, compile,
run a C loop against the plant). Not imported by ``import slspy``.
"""

from slspy.codegen.c import to_c

__all__ = ["to_c"]
