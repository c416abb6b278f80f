"""The one definition of ptc's version (pyproject reads it from here)."""

__version__ = "0.1.0"
