"""Where asset files (meshes) live: the project's assets/ folder, or MJFORMATION_ASSETS."""

from __future__ import annotations

import os
from pathlib import Path

#: The project's assets/ folder (mesh files); the MJFORMATION_ASSETS variable overrides it.
ASSETS_DIR = Path(__file__).resolve().parents[2] / "assets"


def assets_dir() -> Path:
    """The folder relative asset names are looked up in."""
    return Path(os.environ.get("MJFORMATION_ASSETS", ASSETS_DIR))


def asset_path(file: str | Path) -> Path:
    """An asset file's absolute path: ``file`` itself if absolute, else under assets/.

    Raises FileNotFoundError if it does not exist.
    """
    path = Path(file).expanduser()
    if not path.is_absolute():
        path = assets_dir() / path
    if not path.is_file():
        raise FileNotFoundError(f"no such asset file: {path}")
    return path.resolve()
