"""Run specifications: what one run of a campaign is, and its stable content hash.

A :class:`RunSpec` names a scenario file, the ``--set`` overrides applied to it, the controller,
the plant and the seed. Its ``key`` is a SHA-256 over the scenario file's *content* (not its
path), the sorted overrides, controller, plant, seed and the mjformation version, so the same
run has the same key on every machine and in every order; the results store files records
under it. The video flag is not part of it: a video does not change a result.

Seeds: a spec either fixes ``seed`` or leaves it None, in which case the run seed is derived
from the campaign seed and the key (``derive_seed``), never from worker order.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from mjformation.core.version import __version__


@dataclass(frozen=True)
class RunSpec:
    """One run: scenario (path), overrides (``key=value``), controller, plant, seed, video.

    label: a short human name for tables; tags: the grid coordinates of the run
    (e.g. {"trajectory": "wave", "controller": "mpc"}), carried into the results table.
    """

    scenario: str
    overrides: tuple[str, ...] = ()
    controller: str | None = None
    plant: str | None = None
    seed: int | None = None
    video: bool = False
    label: str = ""
    tags: Mapping[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> str:
        """Stable content hash (hex, 16 chars) of everything that determines the result."""
        text = Path(self.scenario).read_text() if Path(self.scenario).is_file() else self.scenario
        # the package version is in the key: --resume after an upgrade re-runs, never mixes
        payload = json.dumps({"scenario": text, "overrides": sorted(self.overrides),
                              "controller": self.controller, "plant": self.plant,
                              "seed": self.seed, "version": __version__},
                             sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def with_seed(self, campaign_seed: int) -> RunSpec:
        """This spec with its seed fixed (derived from the campaign seed if unset)."""
        if self.seed is not None or any(o.startswith("sim.seed=") for o in self.overrides):
            return self  # an explicit seed (field or override) wins
        return replace(self, seed=derive_seed(campaign_seed, self.key))

    def all_overrides(self) -> list[str]:
        out = list(self.overrides)
        if self.seed is not None:
            out.append(f"sim.seed={self.seed}")
        return out

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["overrides"] = list(self.overrides)
        d["tags"] = dict(self.tags)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunSpec:
        d = dict(d)
        d["overrides"] = tuple(d.get("overrides", ()))
        d["tags"] = dict(d.get("tags", {}))
        return cls(**d)


def derive_seed(campaign_seed: int, key: str) -> int:
    """A 31-bit run seed from the campaign seed and the run key."""
    h = hashlib.sha256(f"{campaign_seed}:{key}".encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF
