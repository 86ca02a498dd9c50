"""The thesis' 2.53 error plateau: time-base mismatch or local minimum? (docs/thesis.md)

    .venv/bin/python bench/thesis_plateau.py

Runs the thesis-faithful CLF-CBF and MPC (h = 1, 10) on the straight trajectory, once with the
thesis' time base and once with only the time base made consistent, for 200 and 800 steps,
and prints the formation error at steps 100 and 199 and at the end, beside the closed-form
plateau 0.8 sqrt(10) of MPC h = 1 under the mismatch.
"""

from __future__ import annotations

import math

from mjformation.api import run
from mjformation.metrics import formation_error_series
from mjformation.scenario.load import load_scenario

CASES = (("clf_cbf_thesis", ()), ("mpc_thesis", ("mpc_thesis.horizon=1",)),
         ("mpc_thesis", ("mpc_thesis.horizon=10",)))


def main() -> None:
    print(f"closed-form plateau of MPC h=1 under the mismatch: 0.8 sqrt(10) = "
          f"{0.8 * math.sqrt(10):.4f}")
    print(f"{'controller':<28} {'time base':<11} {'e_100':>8} {'e_199':>8} {'e_end(800)':>11}")
    for ctrl, extra in CASES:
        for base in ("thesis", "consistent"):
            ends = []
            for steps in (200, 800):
                ov = ["sim.plant=linear", "agents.initial.kind=origin",
                      f"{ctrl}.time_base={base}", f"sim.steps={steps}",
                      f"reference.length={steps}", *extra]
                if ctrl == "mpc_thesis":
                    ov.append("mpc_thesis.velocity_noise=0")
                sc = load_scenario("straight_none", ov)
                e = formation_error_series(run(sc, controller=ctrl).trajectory)
                ends.append(e)
            label = ctrl + (" " + extra[0].split(".")[1] if extra else "")
            print(f"{label:<28} {base:<11} {ends[0][100]:8.4f} {ends[0][199]:8.4f} "
                  f"{ends[1][-1]:11.4f}")


if __name__ == "__main__":
    main()
