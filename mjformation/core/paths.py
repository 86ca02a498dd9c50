"""Where the package's data lives: the built-in scenes and the asset files (meshes).

In a checkout (and an editable install) they are the repository's top-level ``scenes/`` and
``assets/`` folders, where users look for them; a wheel carries copies of both inside the
package as ``mjformation/_data/scenes`` and ``mjformation/_data/assets`` (mapped at build time
by ``setup.py``). ``MJFORMATION_ASSETS`` overrides the assets folder.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]


def _data_dir(name: str) -> Path:
    """The wheel's copy if this is an installed package, else the checkout's top-level one."""
    packaged = _PACKAGE / "_data" / name
    return packaged if packaged.is_dir() else _PACKAGE.parent / name


#: The built-in scenario files (``mjformation list``).
SCENES_DIR = _data_dir("scenes")
#: Mesh files named by relative paths in scenarios (``obstacles: - {kind: mesh, file: ...}``).
ASSETS_DIR = _data_dir("assets")


#: extra asset folders (``--assets DIR``), os.pathsep-separated, inherited by worker processes
EXTRA_ASSETS_ENV = "MJFORMATION_ASSET_DIRS"


def assets_dir() -> Path:
    """The folder relative asset names are looked up in."""
    return Path(os.environ.get("MJFORMATION_ASSETS", ASSETS_DIR))


def add_asset_dirs(dirs: list[str] | tuple[str, ...]) -> None:
    """Allow mesh files from ``dirs`` too (the CLI's ``--assets``), for this process and the
    processes it starts."""
    have = [d for d in os.environ.get(EXTRA_ASSETS_ENV, "").split(os.pathsep) if d]
    new = [str(Path(d).expanduser().resolve()) for d in dirs]
    os.environ[EXTRA_ASSETS_ENV] = os.pathsep.join(dict.fromkeys(have + new))


def asset_dirs() -> list[Path]:
    """Every folder mesh files may come from: assets/ (or MJFORMATION_ASSETS), then --assets."""
    extra = [Path(d) for d in os.environ.get(EXTRA_ASSETS_ENV, "").split(os.pathsep) if d]
    return [assets_dir(), *extra]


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
