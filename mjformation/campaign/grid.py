"""Campaign files and grids: a base scenario plus a grid (cartesian product) or a list.

Campaign file (YAML)::

    name: horizon-study
    base: wave_many            # a scenario file (relative to this file) or a built-in name
    seed: 0                    # campaign seed (run seeds derive from it and the run key)
    controllers: [mpc]         # optional: one axis of the grid
    plants: [linear]           # optional: another axis
    grid:                      # key path -> list of values; every combination runs
      mpc.horizon: [1, 5, 10]
      sim.velocity_noise: [0.0, 0.05]
    runs:                      # optional explicit runs, added to the grid's
      - {label: h20, controller: mpc, set: {mpc.horizon: 20}}
    video: [h20]               # labels of runs to render (videos are off otherwise)
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from mjformation.campaign.spec import RunSpec
from mjformation.core.errors import ScenarioError
from mjformation.core.paths import SCENES_DIR
from mjformation.scenario.load import load_scenario

CAMPAIGN_KEYS = ("name", "base", "seed", "controllers", "plants", "grid", "runs", "video",
                 "description")


def resolve_scenario(base: str, relative_to: Path | None = None) -> str:
    """Absolute path of a scenario file, a path relative to a campaign file, or a built-in."""
    cands = [Path(base)]
    if relative_to is not None:
        cands.append(relative_to / base)
    cands += [SCENES_DIR / base, SCENES_DIR / f"{base}.yaml"]
    for c in cands:
        if c.is_file():
            return str(c.resolve())
    raise ScenarioError("no such scenario file (or built-in scenario name)", str(base))


def _fmt_value(v: Any) -> str:
    return yaml.safe_dump(v, default_flow_style=True).strip().removesuffix("...").strip()


def parse_grid_args(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["hinf.rho=0.1,0.3", "hinf.delta=1,2"]`` -> {"hinf.rho": [0.1, 0.3], ...}."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise ScenarioError("a grid axis must look like key.path=v1,v2,...", "<cli>",
                                "--grid", item)
        key, text = item.split("=", 1)
        try:
            values = [yaml.safe_load(v) for v in text.split(",")]
        except yaml.YAMLError:
            raise ScenarioError("grid values must be YAML scalars", "<cli>", key, text)
        if not values or any(v is None for v in values):
            raise ScenarioError("needs at least one value", "<cli>", key, text)
        grid[key.strip()] = values
    return grid


def grid_specs(scenario: str, grid: Mapping[str, Sequence[Any]],
               controllers: Sequence[str | None] = (None,), plants: Sequence[str | None] = (None,),
               base_overrides: Sequence[str] = ()) -> list[RunSpec]:
    """Every combination of the grid's values x controllers x plants."""
    keys = list(grid)
    specs = []
    for ctrl in controllers:
        for plant in plants:
            for combo in itertools.product(*(grid[k] for k in keys)):
                ov = list(base_overrides) + [f"{k}={_fmt_value(v)}" for k, v in zip(keys, combo)]
                tags = {k: v for k, v in zip(keys, combo)}
                if ctrl:
                    tags["controller"] = ctrl
                if plant:
                    tags["plant"] = plant
                label = ", ".join(f"{k}={_fmt_value(v)}" for k, v in tags.items())
                specs.append(RunSpec(scenario=scenario, overrides=tuple(ov), controller=ctrl,
                                     plant=plant, label=label, tags=tags))
    return specs


def load_campaign(path: str | Path) -> tuple[dict[str, Any], list[RunSpec]]:
    """(the campaign file's mapping, its run specs), validated before anything runs."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError("no such campaign file", str(path))
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ScenarioError(f"invalid YAML: {exc}", str(path))
    f = str(path)
    if not isinstance(raw, dict):
        raise ScenarioError("a campaign file must be a mapping", f)
    for k in raw:
        if k not in CAMPAIGN_KEYS:
            raise ScenarioError(f"unknown key; allowed: {', '.join(CAMPAIGN_KEYS)}", f, k, raw[k])
    if "base" not in raw:
        raise ScenarioError("missing required key 'base'", f, "base")
    scenario = resolve_scenario(str(raw["base"]), path.parent)
    seed = raw.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ScenarioError("must be a non-negative integer", f, "seed", seed)
    controllers = raw.get("controllers") or [None]
    plants = raw.get("plants") or [None]
    for key, vals in (("controllers", controllers), ("plants", plants)):
        if not isinstance(vals, list):
            raise ScenarioError("must be a list", f, key, vals)
    grid = raw.get("grid") or {}
    if not isinstance(grid, dict):
        raise ScenarioError("must be a mapping of key path -> list of values", f, "grid", grid)
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ScenarioError("must be a non-empty list of values", f, f"grid.{k}", v)
    specs = grid_specs(scenario, grid, controllers, plants) if (grid or not raw.get("runs")) \
        else []
    for i, run in enumerate(raw.get("runs") or []):
        if not isinstance(run, dict):
            raise ScenarioError("must be a mapping", f, f"runs.{i}", run)
        unknown = set(run) - {"label", "controller", "plant", "set", "seed", "scenario"}
        if unknown:
            raise ScenarioError("unknown key", f, f"runs.{i}.{sorted(unknown)[0]}")
        sets = run.get("set") or {}
        ov = tuple(f"{k}={_fmt_value(v)}" for k, v in sets.items())
        sc = resolve_scenario(run["scenario"], path.parent) if "scenario" in run else scenario
        specs.append(RunSpec(scenario=sc, overrides=ov, controller=run.get("controller"),
                             plant=run.get("plant"), seed=run.get("seed"),
                             label=str(run.get("label", f"run{i}")),
                             tags={"label": str(run.get("label", f"run{i}"))}))
    videos = set(raw.get("video") or [])
    if videos:
        specs = [RunSpec(**{**s.__dict__, "video": s.label in videos}) for s in specs]
    validate_specs(specs)
    return raw, specs


def validate_specs(specs: Sequence[RunSpec]) -> None:
    """Load every spec's scenario with its overrides: bad input stops before any run."""
    for s in specs:
        ov = list(s.all_overrides())
        if s.controller:
            ov.append(f"controller={s.controller}")
        if s.plant:
            ov.append(f"sim.plant={s.plant}")
        load_scenario(s.scenario, ov)
