"""Wall time of a 64-run sweep on the serial, local and ray executors (printed, not asserted).

    .venv/bin/python bench/bench_campaign.py [--steps 200] [--workers N]

The sweep: wave_many on the MuJoCo plant with LQR, 8 seeds x 8 values of lqr.q. Prints each
executor's wall time, runs per second and the speed-up over serial; on this 2-core machine
`local` should come close to 2x. Also checks that every executor produced identical records.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from mjformation.campaign.grid import grid_specs, resolve_scenario
from mjformation.campaign.runner import run_campaign
from mjformation.campaign.worker import TIMING_KEYS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--executors", nargs="+", default=["serial", "local", "ray"])
    args = ap.parse_args()
    grid = {"sim.seed": list(range(8)), "lqr.q": [1, 2, 5, 10, 20, 50, 100, 200]}
    specs = grid_specs(resolve_scenario("wave_many"), grid, ["lqr"], ["mujoco"],
                       [f"sim.steps={args.steps}"])
    print(f"64-run sweep (wave_many, LQR, MuJoCo plant, {args.steps} steps), "
          f"{args.workers} workers, {os.cpu_count()} cores")
    times, digests = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for ex in args.executors:
            t0 = time.perf_counter()
            res = run_campaign(specs, Path(tmp) / ex, ex, workers=args.workers, progress=False)
            times[ex] = time.perf_counter() - t0
            digests[ex] = [json.dumps({k: v for k, v in r["metrics"].items()
                                       if k not in TIMING_KEYS}, sort_keys=True)
                           + r["trajectory_sha256"] for r in res.records]
            print(f"  {ex:<7} {times[ex]:7.2f} s  {64 / times[ex]:6.2f} runs/s  "
                  f"failures {len(res.failures)}")
    base = times.get("serial")
    if base:
        for ex, t in times.items():
            print(f"  speed-up {ex}/serial: {base / t:.2f}x")
    ref = next(iter(digests.values()))
    print("  identical records on every executor:", all(d == ref for d in digests.values()))


if __name__ == "__main__":
    main()
