"""Behaviour cloning of the MPC controller into a small numpy policy, then run through the
safety filter.

    .venv/bin/python docs/examples/bc_mpc.py [--scenario wave_many] [--demos 4] [--steps 100]

1. Demonstrations: the ``mpc`` controller closes the loop (``Simulation(sc, "mpc")``) on
   ``--demos`` seeds with velocity noise; every observation is encoded exactly as
   FormationEnv observes it (``env.encode``) and paired with MPC's command, scaled to the
   env's [-1, 1] action.
2. The policy: one hidden layer of 64 tanh units, inputs standardised, fitted to the scaled
   commands by least squares with L-BFGS (scipy.optimize): no deep-learning framework.
3. Evaluation on held-out seeds in FormationEnv, raw and with ``safety_filter=True``: the
   mean formation error, steps with a contact and the filter's interventions, next to MPC's
   own run on the same seeds.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import minimize

import mjformation as mjf
from mjformation.envs import FormationEnv, safety_available

HIDDEN = 64


def demonstrations(env: FormationEnv, seeds: range) -> tuple[np.ndarray, np.ndarray]:
    """(observations (T, obs size), scaled MPC commands (T, N*d)) over the demo runs."""
    xs, ys = [], []
    umax = env.scenario.agents.max_input
    for seed in seeds:
        sim = mjf.Simulation(env.scenario, controller="mpc")
        obs = sim.reset(seed=seed)
        while not sim.done:
            x = env.encode(obs)
            obs, info = sim.step()                      # MPC acts
            xs.append(x)
            ys.append(np.clip(info.command.u / umax, -1, 1).ravel())
    return np.array(xs, float), np.array(ys, float)


class MlpPolicy:
    """a = W2 tanh(W1 (x - mu) / sigma + b1) + b2, clipped to [-1, 1]."""

    def __init__(self, n_in: int, n_out: int, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.shapes = [(n_in, HIDDEN), (HIDDEN,), (HIDDEN, n_out), (n_out,)]
        self.theta = np.concatenate([rng.normal(0, 1 / np.sqrt(s[0]), s).ravel()
                                     if len(s) == 2 else np.zeros(s) for s in self.shapes])
        self.mu = np.zeros(n_in)
        self.sigma = np.ones(n_in)

    def _unpack(self, theta):
        out, k = [], 0
        for s in self.shapes:
            size = int(np.prod(s))
            out.append(theta[k:k + size].reshape(s))
            k += size
        return out

    def loss(self, theta, x, y, l2=1e-4):
        """Mean squared error (+ L2) and its gradient, by hand."""
        w1, b1, w2, b2 = self._unpack(theta)
        h = np.tanh(x @ w1 + b1)
        err = h @ w2 + b2 - y
        n = len(x)
        value = 0.5 * np.sum(err**2) / n + 0.5 * l2 * (np.sum(w1**2) + np.sum(w2**2))
        g_out = err / n
        g_h = (g_out @ w2.T) * (1 - h**2)
        grads = [x.T @ g_h + l2 * w1, g_h.sum(0), h.T @ g_out + l2 * w2, g_out.sum(0)]
        return value, np.concatenate([g.ravel() for g in grads])

    def fit(self, x, y, iters: int = 500) -> float:
        self.mu, self.sigma = x.mean(0), x.std(0) + 1e-6
        xs = (x - self.mu) / self.sigma
        res = minimize(self.loss, self.theta, args=(xs, y), jac=True, method="L-BFGS-B",
                       options={"maxiter": iters})
        self.theta = res.x
        return float(res.fun)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        w1, b1, w2, b2 = self._unpack(self.theta)
        h = np.tanh(((obs - self.mu) / self.sigma) @ w1 + b1)
        return np.clip(h @ w2 + b2, -1, 1)


def evaluate(env: FormationEnv, policy: MlpPolicy, seeds: range) -> dict[str, float]:
    errors, contacts, interventions = [], 0, 0
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            action = policy(obs).reshape(env.action_space.shape).astype(np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            errors.append(info["formation_error"])
            contacts += bool(info["contacts_agent_obstacle"] + info["contacts_agent_agent"]
                             + info["agent_contacts"])
            interventions += bool(info.get("safety_intervened", False))
            done = terminated or truncated
    return {"error": float(np.mean(errors)), "contacts": contacts,
            "interventions": interventions}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="wave_many")
    ap.add_argument("--demos", type=int, default=4)
    ap.add_argument("--tests", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100)
    args = ap.parse_args()
    overrides = {"sim.steps": args.steps, "sim.velocity_noise": 0.05, "mpc.horizon": 5}
    env = FormationEnv(args.scenario, overrides=overrides, safety_filter=False)
    x, y = demonstrations(env, range(args.demos))
    policy = MlpPolicy(x.shape[1], y.shape[1])
    loss = policy.fit(x, y)
    print(f"{len(x)} MPC samples from {args.demos} runs, policy {x.shape[1]} -> {HIDDEN} -> "
          f"{y.shape[1]}, training loss {loss:.4f}")
    tests = range(100, 100 + args.tests)  # seeds never used for the demonstrations
    errs = []
    for seed in tests:
        sim = mjf.Simulation(env.scenario, controller="mpc")
        sim.reset(seed=seed)
        while not sim.done:
            sim.step()
        errs.append(sim.metrics()["formation_error"]["mean"])
    print(f"  mpc itself           : mean formation error {np.mean(errs):7.3f}")
    runs = [("cloned policy        ", env)]
    if safety_available():
        runs.append(("cloned policy+filter ", FormationEnv(args.scenario, overrides=overrides,
                                                           safety_filter=True)))
    for label, e in runs:
        r = evaluate(e, policy, tests)
        print(f"  {label}: mean formation error {r['error']:7.3f}, steps with contacts "
              f"{r['contacts']:3d}, filter interventions {r['interventions']:3d}")


if __name__ == "__main__":
    main()
