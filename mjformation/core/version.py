"""The package version (one place; mjformation.__version__ and run keys read it)."""

__version__ = "0.1.0"
