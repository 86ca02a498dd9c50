"""The command line: ``mjformation run | check | list | describe | compare | sweep | campaign``."""

from mjformation.cli.main import main

__all__ = ["main"]
