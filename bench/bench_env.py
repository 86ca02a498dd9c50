"""Environment steps per second: FormationEnv on the MuJoCo plant, with and without the
safety filter, against the bare physics underneath it (printed, not asserted).

    .venv/bin/python bench/bench_env.py [--steps 1000] [--reps 5] [--integrators RK4 Euler]

The problem: wave_many (5 agents, 2-D, 5 cylinders) with a 0.1 s control period, so every
environment step is 10 physics substeps of 0.01 s; a random policy (actions drawn once, in
[-1, 1]). Measured, interleaved (one repetition of each, then the next round), ``--reps``
rounds of ``--steps`` steps each, the median reported:

* ``env``          ``FormationEnv.step`` (the whole environment, no filter)
* ``env+filter``   the same with ``safety_filter=True`` (if this Simulation has the filter)
* ``Simulation``   ``Simulation.step(u)`` alone, on the env's own Simulation (the layer
                   below the env: logging, observation, contact classification, checks)
* ``mj_step x10``  ten raw ``mujoco.mj_step`` calls on the same model and data
* the env's own work: ``FormationEnv.step`` over a stand-in Simulation that replays one
  recorded step (command clipping, obstacle distances, observation, reward, info)

Steps per second from per-thread CPU time (``time.thread_time``, what this process got) and
from wall time; the load average is printed because a loaded machine slows the wall figure.
The issue's targets: >= 3,000 env steps/s without the filter, >= 1,500 with.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import mujoco
import numpy as np

from mjformation.envs import FormationEnv, safety_available


def _timed(fn, steps: int) -> tuple[float, float]:
    """(cpu, wall) seconds for ``fn(k)`` over k < steps."""
    c0, w0 = time.thread_time(), time.perf_counter()
    for k in range(steps):
        fn(k)
    return time.thread_time() - c0, time.perf_counter() - w0


def _env_runner(env: FormationEnv, actions: np.ndarray):
    def run(k: int) -> None:
        _, _, terminated, truncated, _ = env.step(actions[k])
        if terminated or truncated:
            env.reset(seed=0)
    return run


def _sim_runner(env: FormationEnv, commands: np.ndarray):
    sim = env.sim

    def run(k: int) -> None:
        if sim.done:
            sim.reset(seed=0)
        sim.step(commands[k])
    return run


def _physics_runner(env: FormationEnv, substeps: int):
    plant = env.sim.plant
    m, d = plant.mj_model, plant.data
    ctrl = np.asarray(plant.ctrl_adr)

    def run(k: int) -> None:
        d.ctrl[ctrl] = 0.5
        for _ in range(substeps):
            mujoco.mj_step(m, d)
    return run


class _Replay:
    """A stand-in Simulation whose ``step`` returns one recorded step: what is left of
    ``FormationEnv.step`` is the environment's own work (command, observation, reward)."""

    def __init__(self, sim, command):
        self.step_result = sim.step(command)

    def step(self, command):
        return self.step_result


def env_own_work(steps: int, reps: int) -> float:
    """Median CPU time [s] of ``steps`` FormationEnv steps over a replayed Simulation step."""
    env = FormationEnv("wave_many", overrides={"sim.control_period": 0.1, "sim.steps": 10})
    env.reset(seed=0)
    action = np.full(env.action_space.shape, 0.3, np.float32)
    env.core.sim = _Replay(env.sim, action * env.core.max_input)
    _timed(lambda k: env.step(action), 200)
    return statistics.median(_timed(lambda k: env.step(action), steps)[0] for _ in range(reps))


def bench(integrator: str, steps: int, reps: int) -> dict[str, tuple[float, float]]:
    overrides = {"sim.control_period": 0.1, "sim.timestep": 0.01, "sim.steps": steps + 1,
                 "sim.integrator": integrator}
    rng = np.random.default_rng(0)
    envs = {"env": FormationEnv("wave_many", overrides=overrides)}
    if safety_available():
        envs["env+filter"] = FormationEnv("wave_many", overrides=overrides, safety_filter=True)
    base = envs["env"]
    n, d = base.core.n, base.core.d
    actions = rng.uniform(-1, 1, (steps, n, d)).astype(np.float32)
    commands = actions.astype(float) * base.core.max_input
    for env in envs.values():
        env.reset(seed=0)
    substeps = base.scenario.sim.substeps
    runners = {name: _env_runner(env, actions) for name, env in envs.items()}
    sim_env = FormationEnv("wave_many", overrides=overrides)
    sim_env.reset(seed=0)
    runners["Simulation"] = _sim_runner(sim_env, commands)
    runners["mj_step x10"] = _physics_runner(sim_env, substeps)
    samples: dict[str, list[tuple[float, float]]] = {k: [] for k in runners}
    for run in runners.values():  # warm-up (numba, caches)
        _timed(run, min(50, steps))
    for _ in range(reps):
        for name, run in runners.items():
            for env in (*envs.values(), sim_env):
                if env.sim.current_step > 0:
                    env.reset(seed=0)
            samples[name].append(_timed(run, steps))
    for env in (*envs.values(), sim_env):
        env.close()
    return {k: (statistics.median(c for c, _ in v), statistics.median(w for _, w in v))
            for k, v in samples.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--integrators", nargs="+", default=["RK4", "Euler"])
    args = ap.parse_args()
    print(f"FormationEnv on wave_many: 5 agents, MuJoCo plant, 10 substeps per step; "
          f"{args.reps} interleaved repetitions of {args.steps} steps, median; "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} "
          f"{os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    if not safety_available():
        print("  (the safety filter is not in this Simulation yet: env+filter skipped)")
    for integrator in args.integrators:
        res = bench(integrator, args.steps, args.reps)
        print(f"\nsim.integrator = {integrator}"
              + ("  (the scenario default)" if integrator == "RK4" else ""))
        print(f"  {'':<12} {'steps/s cpu':>12} {'steps/s wall':>13} {'us/step cpu':>12}")
        for name, (cpu, wall) in res.items():
            print(f"  {name:<12} {args.steps / cpu:12.0f} {args.steps / wall:13.0f} "
                  f"{1e6 * cpu / args.steps:12.1f}")
        per = {k: 1e6 * c / args.steps for k, (c, _) in res.items()}
        print(f"  overhead per step (cpu): env over Simulation "
              f"{per['env'] - per['Simulation']:.1f} us, Simulation over mj_step x10 "
              f"{per['Simulation'] - per['mj_step x10']:.1f} us, env over mj_step x10 "
              f"{per['env'] - per['mj_step x10']:.1f} us")
        if "env+filter" in per:
            print(f"  the filter costs {per['env+filter'] - per['env']:.1f} us per step")
    own = env_own_work(args.steps, args.reps)
    print(f"\nthe env's own work per step (Simulation.step replayed): {1e6 * own / args.steps:.1f}"
          f" us cpu")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
