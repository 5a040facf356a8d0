"""Sphinx configuration: the guides (docs/*.md, through myst-parser) and the API reference.

Build (warnings are errors)::

    sphinx-build -W --keep-going -b html docs docs/_build/html

The API pages (``docs/api/*.rst``) are written here at every build from the ``__all__`` of each public
module (:func:`_api.write_pages`), so the reference cannot drift from what slspy exports.
"""

from __future__ import annotations

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "src"))
os.environ.setdefault("MPLBACKEND", "Agg")

import _api  # noqa: E402

import slspy  # noqa: E402

project = "slspy"
author = "the slspy authors"
copyright = "2026, the slspy authors"
release = slspy.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "myst_parser",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "figures/paper.md", "README.md"]
templates_path = ["_templates"]

# numpydoc-style docstrings through napoleon
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_preprocess_types = False

autosummary_generate = True
autosummary_imported_members = True
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the numpydoc Parameters sections state the types
autoclass_content = "class"

myst_heading_anchors = 3

# A word of a numpydoc type ("shape (steps, n_u)") becomes a cross-reference; when several classes have an
# attribute of that name Sphinx warns that the (meaningless) target is ambiguous. Every other warning is an error.
suppress_warnings = ["ref.python"]

html_theme = "alabaster"
html_static_path: list[str] = []
html_title = f"slspy {release}"

_api.write_pages(os.path.join(HERE, "api"))
