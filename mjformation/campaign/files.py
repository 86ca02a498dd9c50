"""The campaign's output folder: what it may write there, and how it writes.

* **Writes never follow a symlink**: every file is written to a new temporary file in its
  folder (``O_EXCL``) and renamed over the target, so a symlink at the target is replaced, never
  written through; a symlinked ``--out``, ``records/`` or ``runs/`` is refused.
* **Only its own files**: a campaign folder's ``campaign.json`` lists the tables and charts the
  campaign wrote (``files``); any other file with a name the campaign would write (an unrelated
  ``results.md``) is refused before anything runs.
* **Write errors are one line** (:class:`OutputError`: disk full, read-only folder), and the
  temporary file is removed.
* **Names are safe**: a campaign's ``name`` passes :func:`mjformation.core.validation.safe_name`
  (one folder name: no separators, no control characters, bounded length), a name made from a
  file name :func:`~mjformation.core.validation.name_from_stem`.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mjformation.core.errors import MjformationError, ScenarioError

#: names of the files a campaign writes at the top of its folder (besides records/ and runs/)
OWN_FILE = re.compile(r"^(campaign\.json|summary\.json|results(_[\w.-]+)?\.(csv|json|md)|"
                      r"(sweep|bars)_[\w.-]+\.png)$")
SUBDIRS = ("records", "runs")


class OutputError(MjformationError):
    """The output folder cannot be written (disk full, read-only, gone): one line."""


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
    os.fsync(fd)


def write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, replacing (never following) a symlink there."""
    path = Path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".part")
        try:
            _write_all(fd, data)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None and os.path.lexists(tmp):
            os.unlink(tmp)
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def write_text(path: Path, text: str) -> Path:
    return write_bytes(path, text.encode())


def make_dir(path: Path) -> Path:
    """``path`` as a real folder (created with its parents), never a symlink."""
    path = Path(path)
    if path.is_symlink():
        raise OutputError(f"{path} is a symlink; the campaign does not write through links")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {path}: {exc.strerror or exc}") from None
    return path


def read_json(path: Path) -> Any:
    """The JSON in the regular file ``path`` (not a symlink), or None if it cannot be read."""
    if path.is_symlink() or not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None


def read_campaign_json(root: Path) -> dict[str, Any] | None:
    """The folder's campaign.json if it is one of ours (a mapping with ``specs``), else None."""
    data = read_json(root / "campaign.json")
    return data if isinstance(data, dict) and isinstance(data.get("specs"), list) else None


def owned_files(root: Path) -> set[str]:
    """The top-level files the campaign of this folder wrote (from its campaign.json)."""
    data = read_campaign_json(root)
    if data is None:
        return set()
    files = data.get("files")
    if not isinstance(files, list):  # a folder of an earlier version: its tables are ours
        return {p.name for p in root.iterdir() if OWN_FILE.match(p.name)}
    return {str(f) for f in files} | {"campaign.json", "summary.json"}


def check_out_folder(root: Path) -> None:
    """Refuse, before anything is written, an ``--out`` the campaign cannot or must not use."""
    root = Path(root)
    where = str(root)
    if root.is_symlink():
        raise ScenarioError("is a symlink; give the folder it points to", "<cli>", "--out", where)
    if root.exists() and not root.is_dir():
        raise ScenarioError("exists and is not a folder", "<cli>", "--out", where)
    parent = root
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ScenarioError(f"{parent} is not a writable folder", "<cli>", "--out", where)
    if not root.exists():
        return
    for sub in SUBDIRS:
        p = root / sub
        if p.is_symlink() or (p.exists() and not p.is_dir()):
            raise ScenarioError(f"{sub}/ is a symlink or a file; the campaign writes only into "
                                "real folders", "<cli>", "--out", where)
    ours = owned_files(root)
    foreign = sorted(p.name for p in root.iterdir()
                     if OWN_FILE.match(p.name) and p.name not in ours)
    if foreign:
        raise ScenarioError(f"holds {', '.join(foreign[:5])}, which no campaign wrote here; "
                            "remove it or choose another --out", "<cli>", "--out", where)


def write_campaign_json(root: Path, data: dict[str, Any], files: Iterable[str] = ()) -> Path:
    """campaign.json with ``files``: those an earlier pass wrote plus ``files``."""
    known = owned_files(root) - {"campaign.json", "summary.json"}
    data = {**data, "files": sorted(known | set(files))}
    return write_text(root / "campaign.json", json.dumps(data, indent=1))


def add_owned_files(root: Path, paths: Iterable[Path]) -> None:
    """Record the tables and charts just written in the folder's campaign.json."""
    data = read_campaign_json(root)
    if data is None:
        return
    names = [Path(p).name for p in paths if Path(p).parent == Path(root)]
    write_campaign_json(root, data, names)
