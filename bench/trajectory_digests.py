"""Behaviour check for refactors: SHA-256 digests of every trajectory array.

Runs every built-in scene with its default controller, every ``compare --preset thesis``
row (seed 0) and every ``compare --preset default`` row (the default controllers on the
MuJoCo plant), without writing anything, and hashes each array of the resulting
``Trajectory`` (the timing arrays ``controller_time`` and ``solve_time`` excluded: they
measure the machine). A refactor that changes no behaviour leaves every digest equal.

    python bench/trajectory_digests.py --record tests/data/trajectory_digests.json
    python bench/trajectory_digests.py --check  tests/data/trajectory_digests.json

``--check`` prints each run that differs (and which arrays) and exits 1 if any does.
``--only SUBSTRING`` restricts to the runs whose label contains it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

TIMING_ARRAYS = ("controller_time", "solve_time")
ARRAYS = ("t", "positions", "velocities", "ref_positions", "ref_velocities", "centre",
          "offsets", "commands", "status", "iterations", "slack", "violation", "fallback",
          "contacts_agent_obstacle", "contacts_agent_agent", "modes", "active")


def _api():
    """(load_scenario, run, built-in scene paths, compare specs): the public API."""
    import mjformation as m
    from mjformation.campaign.compare import compare_specs

    return m.load_scenario, m.run, m.builtin_scenarios(), _specs(compare_specs)


def _specs(compare_specs):
    """The thesis preset (seed 0) and the default preset (MuJoCo plant, every controller)."""
    return [("thesis", s) for s in compare_specs("thesis", seeds=1)] + \
        [("default", s) for s in compare_specs("default")]


def array_digest(a: np.ndarray) -> str:
    """SHA-256 of an array's dtype, shape and bytes (strings hashed as UTF-8 text)."""
    a = np.asarray(a)
    h = hashlib.sha256(f"{a.dtype.kind}{a.shape}".encode())
    if a.dtype.kind in "UO":
        h.update("\x1f".join(str(x) for x in a.ravel()).encode())
    else:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


def cases():
    """(label, scenario path, overrides) for every case, in a fixed order."""
    _, _, scenes, specs = _api()
    out = [(f"scene/{p.stem}", str(p), []) for p in scenes]
    for preset, spec in specs:
        ov = spec.all_overrides()
        if spec.controller:
            ov.append(f"controller={spec.controller}")
        if spec.plant:
            ov.append(f"sim.plant={spec.plant}")
        out.append((f"{preset}/{spec.label}", spec.scenario, ov))
    return out


def digests(only: str = "") -> dict[str, dict[str, str]]:
    load_scenario, run, _, _ = _api()
    result = {}
    for label, path, ov in cases():
        if only and only not in label:
            continue
        t0 = time.perf_counter()
        sc = load_scenario(path, overrides=ov)
        traj = run(sc).trajectory
        d = {name: array_digest(getattr(traj, name)) for name in ARRAYS}
        d["termination"] = traj.termination
        d["events"] = hashlib.sha256(json.dumps(traj.events, sort_keys=True,
                                                default=str).encode()).hexdigest()[:24]
        result[label] = d
        print(f"{label:40s} {time.perf_counter() - t0:6.1f} s  {d['positions'][:12]}",
              flush=True)
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--record", type=Path)
    g.add_argument("--check", type=Path)
    ap.add_argument("--only", default="")
    args = ap.parse_args(argv)
    now = digests(args.only)
    if args.record:
        args.record.parent.mkdir(parents=True, exist_ok=True)
        args.record.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(now)} runs in {args.record}")
        return 0
    stored = json.loads(args.check.read_text())
    bad = 0
    for label, d in now.items():
        ref = stored.get(label)
        if ref is None:
            print(f"NEW      {label}")
            bad += 1
            continue
        diff = [k for k in sorted(set(d) | set(ref)) if d.get(k) != ref.get(k)]
        if diff:
            print(f"DIFFERS  {label}: {', '.join(diff)}")
            bad += 1
    missing = [k for k in stored if k not in now and (not args.only or args.only in k)]
    for label in missing:
        print(f"MISSING  {label}")
    print(f"{len(now) - bad} of {len(now)} runs identical, {len(missing)} missing")
    return 1 if bad or missing else 0


if __name__ == "__main__":
    sys.exit(main())
