"""A random policy in FormationEnv, with and without the safety filter.

    .venv/bin/python docs/examples/random_policy.py [--scenario wave_many] [--steps 200]
                                                    [--seeds 3] [--plant mujoco]

Uniform random actions in [-1, 1] (scaled to the input bound) drive every agent; the same
seeded actions run twice, once raw and once through the CBF safety filter
(``safety_filter=True``). Printed per run: the steps with a contact (MuJoCo, agent-obstacle
or agent-agent), the steps where the filter changed the command, and the mean return.
"""

from __future__ import annotations

import argparse

import numpy as np

from mjformation.envs import FormationEnv, safety_available


def rollout(env: FormationEnv, seed: int) -> dict[str, float]:
    """One episode of random actions (drawn from ``seed``): contact and filter counts."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    contacts = interventions = 0
    ret = 0.0
    done = False
    while not done:
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        ret += reward
        contacts += bool(info.get("contacts_agent_obstacle", 0)
                         + info.get("contacts_agent_agent", 0) + info["agent_contacts"])
        interventions += bool(info.get("safety_intervened", False))
        done = terminated or truncated
    return {"contacts": contacts, "interventions": interventions, "return": ret}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="wave_many")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--plant", default="mujoco")
    args = ap.parse_args()
    overrides = {"sim.steps": args.steps, "sim.control_period": 0.1}
    modes = [False, True] if safety_available() else [False]
    if not safety_available():
        print("(no safety filter in this Simulation: the filtered run is skipped)")
    for filtered in modes:
        env = FormationEnv(args.scenario, overrides=overrides, plant=args.plant,
                           safety_filter=filtered)
        runs = [rollout(env, seed) for seed in range(args.seeds)]
        env.close()
        label = "with the filter   " if filtered else "without the filter"
        print(f"{label}: steps with contacts {sum(r['contacts'] for r in runs):4d}, "
              f"interventions {sum(r['interventions'] for r in runs):4d}, mean return "
              f"{np.mean([r['return'] for r in runs]):10.1f}  ({args.seeds} seeds x "
              f"{args.steps} steps, {args.scenario}, {args.plant} plant)")


if __name__ == "__main__":
    main()
