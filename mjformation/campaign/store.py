"""The results store: one JSON record per finished run, written atomically.

Layout: ``<campaign>/records/<key>.json``. A record is written to a temporary file in the same
folder and renamed into place (``os.replace`` is atomic on POSIX), so an interrupted campaign
never leaves a half-written record: every record present is complete, and ``--resume`` runs
exactly the specs whose key has no record (failed runs are re-run too unless asked not to).
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import osqp
import scipy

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
        self.records_dir.mkdir(parents=True, exist_ok=True)
        for stale in self.records_dir.glob(".tmp-*.part"):  # left by a killed campaign
            stale.unlink(missing_ok=True)

    def path(self, key: str) -> Path:
        return self.records_dir / f"{key}.json"

    def has(self, key: str, include_failed: bool = True) -> bool:
        p = self.path(key)
        if not p.is_file():
            return False
        return include_failed or self.get(key).get("status") == "ok"

    def get(self, key: str) -> dict[str, Any]:
        return json.loads(self.path(key).read_text())

    def put(self, record: dict[str, Any]) -> Path:
        """Write ``record`` (which has a ``key``) atomically."""
        final = self.path(record["key"])
        fd, tmp = tempfile.mkstemp(dir=self.records_dir, prefix=".tmp-", suffix=".part")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(record, f, indent=1, default=_default)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, final)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return final

    def records(self) -> Iterator[dict[str, Any]]:
        for p in sorted(self.records_dir.glob("[!.]*.json")):
            yield json.loads(p.read_text())


def _default(o: Any) -> Any:
    try:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, (np.floating, np.integer, np.bool_)):
            return o.item()
    except ImportError:  # pragma: no cover
        pass
    return str(o)
