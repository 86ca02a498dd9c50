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

``name`` names ``results/<name>``: it must be a safe folder name
(:func:`~mjformation.core.validation.safe_name`).
``load_campaign(path, sets)`` applies command-line ``--set KEY=VALUE``: a campaign key
(``seed``, ``name``, ...) replaces the file's; any other key is a scenario override given to
every run (before the run's own grid values and ``set:``).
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
from mjformation.core.validation import safe_name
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


def split_sets(sets: Sequence[str]) -> tuple[dict[str, Any], list[str]]:
    """``--set`` items of a campaign: (campaign keys -> values, scenario overrides)."""
    keys: dict[str, Any] = {}
    overrides: list[str] = []
    for item in sets:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise ScenarioError("must look like key=value", "<cli>", "--set", item)
        if key.strip() in CAMPAIGN_KEYS:
            try:
                keys[key.strip()] = yaml.safe_load(text)
            except yaml.YAMLError:
                raise ScenarioError("value is not valid YAML", "<cli>", f"--set {key}", text)
        else:
            overrides.append(item)
    return keys, overrides


def _check_label(label: Any, f: str, key: str) -> str:
    text = str(label)
    if len(text) > 200 or any(ord(c) < 32 or ord(c) == 127 for c in text):
        raise ScenarioError("must be one line of at most 200 characters", f, key, text[:80])
    return text


def load_campaign(path: str | Path, sets: Sequence[str] = ()
                  ) -> tuple[dict[str, Any], list[RunSpec]]:
    """(the campaign file's mapping, its run specs), validated before anything runs;
    ``sets``: command-line ``--set`` items (see the module docstring)."""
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
    cli_keys, cli_overrides = split_sets(sets)
    raw = {**raw, **cli_keys}
    if "name" in raw:
        safe_name(raw["name"], f, "name")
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
    specs = grid_specs(scenario, grid, controllers, plants, cli_overrides) \
        if (grid or not raw.get("runs")) else []
    runs = raw.get("runs") or []
    if not isinstance(runs, list):
        raise ScenarioError("must be a list of runs", f, "runs", runs)
    for i, run in enumerate(runs):
        if not isinstance(run, dict):
            raise ScenarioError("must be a mapping", f, f"runs.{i}", run)
        unknown = set(run) - {"label", "controller", "plant", "set", "seed", "scenario"}
        if unknown:
            raise ScenarioError("unknown key", f, f"runs.{i}.{sorted(unknown)[0]}")
        run_sets = run.get("set") or {}
        if not isinstance(run_sets, dict):
            raise ScenarioError("must be a mapping of key path -> value", f, f"runs.{i}.set",
                                run_sets)
        ov = tuple(cli_overrides) + tuple(f"{k}={_fmt_value(v)}" for k, v in run_sets.items())
        sc = resolve_scenario(str(run["scenario"]), path.parent) if "scenario" in run \
            else scenario
        label = _check_label(run.get("label", f"run{i}"), f, f"runs.{i}.label")
        specs.append(RunSpec(scenario=sc, overrides=ov, controller=run.get("controller"),
                             plant=run.get("plant"), seed=run.get("seed"), label=label,
                             tags={"label": label}))
    video = raw.get("video") or []
    if not isinstance(video, list):
        raise ScenarioError("must be a list of run labels", f, "video", video)
    videos = {str(v) for v in video}
    if videos:
        specs = [RunSpec(**{**s.__dict__, "video": s.label in videos}) for s in specs]
    validate_specs(specs)
    return raw, specs


def validate_specs(specs: Sequence[RunSpec]) -> list:
    """Load every spec's scenario with its overrides: bad input stops before any run.
    Returns the loaded scenarios (in spec order)."""
    loaded = []
    for s in specs:
        ov = list(s.all_overrides())
        if s.controller:
            ov.append(f"controller={s.controller}")
        if s.plant:
            ov.append(f"sim.plant={s.plant}")
        loaded.append(load_scenario(s.scenario, ov))
    return loaded
