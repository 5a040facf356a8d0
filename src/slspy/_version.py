"""The version of slspy (private; read it as ``slspy.__version__``).

Its own module, below everything, so that the file writer can stamp files
without importing the package's ``__init__`` (pyproject.toml declares the same
version; tests/io/test_cli.py checks that they agree).
"""

__version__ = "0.1.0"
