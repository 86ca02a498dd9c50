"""Where the package's data lives: the built-in scenes and the asset files (meshes).

In a checkout (and an editable install) they are the repository's top-level ``scenes/`` and
``assets/`` folders, where users look for them; a wheel carries copies of both inside the
package as ``mjformation/_data/scenes`` and ``mjformation/_data/assets`` (mapped at build time
by ``setup.py``). ``MJFORMATION_ASSETS`` overrides the assets folder.

Mesh files are confined: :func:`asset_path` accepts only a regular file of a mesh type
(:data:`MESH_SUFFIXES`) that resolves, after every symlink, inside one of
:func:`asset_dirs` (assets/ and the folders given with ``--assets DIR``).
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


#: mesh types a scenario may name (self-contained formats trimesh reads)
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb")
#: largest mesh file read [bytes]
MESH_MAX_BYTES = 64 * 2**20


class AssetPathError(ValueError):
    """A mesh file outside the asset folders, of a type not read, or not a regular file."""


def _inside(path: Path, folders: list[Path]) -> bool:
    return any(path == d or d in path.parents for d in folders)


def asset_path(file: str | Path) -> Path:
    """A mesh file's resolved absolute path: an absolute ``file`` as given, a relative one
    under the first asset folder (:func:`asset_dirs`) that has it.

    Raises FileNotFoundError if it exists in none; AssetPathError if it resolves (symlinks
    followed) outside every asset folder, is not a regular file, is not a mesh type of
    :data:`MESH_SUFFIXES` or is larger than :data:`MESH_MAX_BYTES`.
    """
    text = str(file)
    if not text or "\0" in text:
        raise AssetPathError("must name a mesh file")
    folders = asset_dirs()
    try:
        path = Path(text).expanduser()
        candidates = [path] if path.is_absolute() else [d / path for d in folders]
        found = next((c for c in candidates if c.exists()), None)
        if found is None:
            raise FileNotFoundError("no such mesh file in "
                                    f"{os.pathsep.join(map(str, folders))}")
        real = found.resolve()
        inside = _inside(real, [d.resolve() for d in folders])
    except (OSError, RuntimeError) as err:  # a name too long, a symlink loop, ...
        if isinstance(err, FileNotFoundError):
            raise
        raise AssetPathError(f"cannot resolve the mesh file: {err}") from None
    if not inside:
        raise AssetPathError("a mesh file must lie inside assets/ or a folder given with "
                             "--assets DIR (symlinks followed)")
    if real.suffix.lower() not in MESH_SUFFIXES:
        raise AssetPathError(f"not a mesh file type read: {', '.join(MESH_SUFFIXES)}")
    if not real.is_file():
        raise AssetPathError("not a regular file")
    if real.stat().st_size > MESH_MAX_BYTES:
        raise AssetPathError(f"mesh file larger than {MESH_MAX_BYTES // 2**20} MiB")
    return real
