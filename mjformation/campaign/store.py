"""The results store: one JSON record per finished run, written atomically.

Layout: ``<campaign>/records/<key>.json``. A record is written to a temporary file in the same
folder and renamed into place (``os.replace`` is atomic on POSIX), so an interrupted campaign
never leaves a half-written record: every record present is complete, and ``--resume`` runs
exactly the specs whose key has no record (failed runs are re-run too unless asked not to).

A record that cannot be read back (truncated by a full disk, edited, a symlink) is not a
record: :meth:`ResultStore.quarantine` moves it aside to ``<key>.json.corrupt`` (``-1``,
``-2``, ... if taken) so that ``--resume`` runs it again. Opening a store writes nothing;
:meth:`ResultStore.prepare` creates the folder once the campaign's arguments are all valid.
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import osqp
import scipy

from mjformation.campaign.files import OutputError, make_dir, read_json, write_text
from mjformation.core.version import __version__


def versions() -> dict[str, str]:
    """Versions of what determines a result (recorded with every run)."""
    return {"mjformation": __version__, "mujoco": mujoco.__version__,
            "numpy": np.__version__, "scipy": scipy.__version__,
            "osqp": getattr(osqp, "__version__", "?"), "python": platform.python_version()}


class ResultStore:
    """Records of finished runs under ``root/records``."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.records_dir = self.root / "records"

    def prepare(self) -> None:
        """Create the records folder and remove temporary files a killed campaign left."""
        make_dir(self.records_dir)
        for stale in self.records_dir.glob(".tmp-*.part"):
            stale.unlink(missing_ok=True)

    def path(self, key: str) -> Path:
        return self.records_dir / f"{key}.json"

    def present(self, key: str) -> bool:
        """A file is there under ``key`` (a valid record or not)."""
        return os.path.lexists(self.path(key))

    def load(self, key: str) -> dict[str, Any] | None:
        """The record of ``key``, or None if there is none or it cannot be read back."""
        rec = read_json(self.path(key))
        if not isinstance(rec, dict) or rec.get("key") != key or "status" not in rec \
                or not isinstance(rec.get("spec"), dict):
            return None
        return rec

    def has(self, key: str, include_failed: bool = True) -> bool:
        rec = self.load(key)
        return rec is not None and (include_failed or rec.get("status") == "ok")

    def get(self, key: str) -> dict[str, Any]:
        rec = self.load(key)
        if rec is None:
            raise KeyError(key)
        return rec

    def quarantine(self, key: str) -> Path:
        """Move the unreadable file of ``key`` aside (the link itself, if it is one)."""
        src = self.path(key)
        dst = src.with_name(src.name + ".corrupt")
        n = 0
        while os.path.lexists(dst):
            n += 1
            dst = src.with_name(f"{src.name}.corrupt-{n}")
        try:
            os.replace(src, dst)
        except OSError as exc:
            raise OutputError(f"cannot move {src} aside: {exc.strerror or exc}") from None
        return dst

    def put(self, record: dict[str, Any]) -> Path:
        """Write ``record`` (which has a ``key``) atomically; an OSError is an OutputError."""
        return write_text(self.path(record["key"]), json.dumps(record, indent=1,
                                                               default=_default))

    def records(self) -> Iterator[dict[str, Any]]:
        for p in sorted(self.records_dir.glob("[!.]*.json")):
            rec = self.load(p.stem)
            if rec is not None:
                yield rec


def _default(o: Any) -> Any:
    try:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, (np.floating, np.integer, np.bool_)):
            return o.item()
    except ImportError:  # pragma: no cover
        pass
    return str(o)
