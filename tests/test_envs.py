"""The learning environments (mjformation.envs): Gymnasium's and PettingZoo's own API checks on
a 2-D and a 3-D scene, reproducible resets, action scaling, the observation's obstacle points,
contact termination, the safety filter's report, vector envs and bad constructor arguments."""

from __future__ import annotations

import dataclasses
import re
import runpy
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import mjformation as mjf
from mjformation.envs import FormationEnv, FormationParallelEnv, _deps, safety_available

gym = pytest.importorskip("gymnasium", reason="the optional extra mjformation[rl] (gymnasium, "
                          "pettingzoo) is not installed")
pytest.importorskip("pettingzoo", reason="the optional extra mjformation[rl] is not installed")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from pettingzoo.test import parallel_api_test  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"sim.steps": 20}
SCENES = ["wave_many", "helix_3d"]  # 2-D cylinders; 3-D spheres, boxes and a mesh
needs_filter = pytest.mark.skipif(not safety_available(), reason="the safety filter is not in "
                                  "this Simulation yet (StepInfo.safety)")

#: two agents 2 units apart on a collision course (drive agent 0 +x, agent 1 -x)
CRASH = {"agents.count": 2, "sim.control_period": 0.1, "sim.steps": 20,
         "agents.initial": {"kind": "explicit", "positions": [[0, 0], [2, 0]]}}
CRASH_ACTION = np.array([[1.0, 0.0], [-1.0, 0.0]], np.float32)


@pytest.fixture(autouse=True)
def _quiet_unbounded_box():
    with warnings.catch_warnings():  # the observations are unbounded on purpose
        warnings.filterwarnings("ignore", message=".*Box observation space (min|max)imum")
        yield


@pytest.mark.parametrize("name", SCENES)
def test_gymnasium_env_checker(name):
    env = FormationEnv(name, overrides=SHORT)
    check_env(env, skip_render_check=True)
    n, d = env.scenario.agents.count, env.scenario.agents.dim
    k = len(env.sim.obstacles)
    assert env.action_space.shape == (n, d)
    assert env.observation_space.shape == (2 * n * d + d + n * k * (d + 1),)
    local = FormationEnv(name, overrides=SHORT, observation="local", max_neighbours=2)
    check_env(local, skip_render_check=True)
    assert local.observation_space.shape == (n, 3 * d + 2 * (3 * d + 1) + k * (d + 1))


@pytest.mark.parametrize("name", SCENES)
def test_pettingzoo_parallel_api(name):
    env = FormationParallelEnv(name, overrides=SHORT)
    parallel_api_test(env, num_cycles=25)  # runs past the 20 steps: truncation ends it
    assert len(env.possible_agents) == env.scenario.agents.count


def test_parallel_rewards_split_the_team_reward():
    team = FormationEnv("wave_many", overrides=SHORT)
    par = FormationParallelEnv("wave_many", overrides=SHORT)
    team.reset(seed=4)
    par.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(-1, 1, team.action_space.shape).astype(np.float32)
        _, r, _, _, info = team.step(a)
        _, rewards, _, _, _ = par.step({f"agent_{i}": a[i] for i in range(len(a))})
        assert sum(rewards.values()) == pytest.approx(r, rel=1e-12)
        assert info["agent_rewards"] == pytest.approx(list(rewards.values()), rel=1e-12)
        assert -r == pytest.approx(info["formation_cost"] + info["control_cost"]
                                   + info["contact_cost"])
    np.testing.assert_allclose(par.state(), team.core.team_observation())


def test_reset_is_reproducible_and_is_the_simulations_run():
    over = {**SHORT, "sim.velocity_noise": 0.05, "agents.initial":
            {"kind": "random", "low": -6, "high": 6}}
    a, b = FormationEnv("wave_none", overrides=over), FormationEnv("wave_none", overrides=over)
    actions = np.random.default_rng(1).uniform(-1, 1, (6,) + a.action_space.shape)

    def rollout(env, seed):
        out = [env.reset(seed=seed)[0]]
        out += [env.step(u.astype(np.float32))[0] for u in actions]
        return np.array(out)

    first = rollout(a, 7)
    np.testing.assert_array_equal(first, rollout(b, 7))
    np.testing.assert_array_equal(first, rollout(a, 7))        # again, after other steps
    assert not np.allclose(first, rollout(b, 8))               # another start and noise
    sim = mjf.Simulation(a.scenario, plant="mujoco")            # the env's run is seed 7's
    np.testing.assert_array_equal(a.encode(sim.reset(seed=7)), first[0])
    # without a seed, the run seed comes from the env's generator (seeded by the last seed)
    a.reset(seed=3)
    s1 = a.reset()[1]["run_seed"]
    a.reset(seed=3)
    assert a.reset()[1]["run_seed"] == s1


def test_action_scaling_and_clipping():
    env = FormationEnv("wave_none", overrides=SHORT)
    umax = env.scenario.agents.max_input
    env.reset(seed=0)
    a = np.zeros(env.action_space.shape, np.float32)
    a[0] = [0.5, -3.0]                                          # -3 is clipped to -1
    env.step(a)
    np.testing.assert_allclose(env.sim.trajectory().commands[-1][0], [0.5 * umax, -umax])
    raw = FormationEnv("wave_none", overrides=SHORT, scale_actions=False)
    assert raw.action_space.high.max() == pytest.approx(umax)
    raw.reset(seed=0)
    a[0] = [0.5, -3.0]
    raw.step(a)
    np.testing.assert_allclose(raw.sim.trajectory().commands[-1][0], [0.5, -3.0])


def test_obstacle_slots_are_the_nearest_points_in_range():
    env = FormationEnv("wave_many", overrides=SHORT, sensing_range=12.0)
    obs, _ = env.reset(seed=0)
    n, d = env.core.n, env.core.d
    k = env.core.k
    slots = obs[2 * n * d + d:].reshape(n, k, d + 1)
    p = env.sim.observation.positions
    for i in range(n):
        dist = np.array([ob.signed_distance(p[i:i + 1])[0] for ob in env.sim.obstacles])
        near = np.array([ob.nearest_point(p[i:i + 1])[0] for ob in env.sim.obstacles])
        order = np.argsort(dist)
        seen = dist[order] <= 12.0
        assert slots[i, :, d].tolist() == seen.astype(float).tolist()
        np.testing.assert_allclose(slots[i, seen, :d], (near - p[i])[order][seen], atol=1e-5)
        assert not slots[i, ~seen].any()                      # padding: all zeros
    blind, _ = FormationEnv("wave_many", overrides=SHORT, sensing_range=1e-3).reset(seed=0)
    assert not blind[2 * n * d + d:].any()


def test_local_observation_neighbours():
    env = FormationParallelEnv("wave_none", overrides=SHORT, max_neighbours=2,
                               sensing_range=np.inf)
    obs, _ = env.reset(seed=0)
    d = env.core.d
    p = env.core.sim.observation.positions
    o0 = obs["agent_0"]
    dist = np.linalg.norm(p - p[0], axis=1)
    nearest = np.argsort(np.where(np.arange(len(p)) == 0, np.inf, dist))[0]
    np.testing.assert_allclose(o0[3 * d:4 * d], p[nearest] - p[0], atol=1e-5)
    assert o0[3 * d + 3 * d] == 1.0                               # the present flag


def test_contact_terminates_when_asked():
    env = FormationEnv("wave_none", overrides=CRASH, terminate_on_contact=True)
    env.reset(seed=0)
    for _ in range(20):
        _, r, terminated, truncated, info = env.step(CRASH_ACTION)
        if terminated:
            break
    assert terminated and not truncated and env.sim.current_step < 10
    assert info["agent_contacts"] == 2 and info["contact_cost"] == pytest.approx(20.0)
    free = FormationEnv("wave_none", overrides=CRASH)
    free.reset(seed=0)
    ends = [free.step(CRASH_ACTION)[2:4] for _ in range(20)]
    assert not any(t for t, _ in ends) and ends[-1] == (False, True)   # truncated at 20


@needs_filter
def test_safety_filter_intervenes_and_reports():
    env = FormationEnv("wave_none", overrides=CRASH, safety_filter=True,
                       terminate_on_contact=True)
    assert env.filtered
    env.reset(seed=0)
    report = []
    for _ in range(20):
        _, _, terminated, truncated, info = env.step(CRASH_ACTION)
        report.append(info)
        assert not terminated
    assert truncated
    assert any(i["safety_intervened"] for i in report)
    assert all(i["agent_contacts"] == 0 and i["contacts_agent_agent"] == 0 for i in report)
    assert max(i["safety_correction"] for i in report) > 0
    assert {"safety_relaxed", "safety_fallback", "safety_slack", "safety_status"} <= set(info)
    assert not FormationEnv("wave_none", overrides=CRASH, safety_filter=False).filtered


def test_gymnasium_make_and_sync_vector_env():
    for env_id, shape in (("mjformation/Formation-v0", (2, 5 * 4 + 2 + 5 * 5 * 3)),
                          ("mjformation/FormationLocal-v0", (2, 5, 6 + 4 * 7 + 5 * 3))):
        vec = gym.vector.SyncVectorEnv([
            lambda env_id=env_id: gym.make(env_id, scenario="wave_many", overrides=SHORT)] * 2)
        obs, _ = vec.reset(seed=[1, 2])
        assert obs.shape == shape
        obs, rew, term, trunc, info = vec.step(vec.action_space.sample())
        assert obs.shape == shape and rew.shape == (2,) and "formation_error" in info
        vec.close()


def test_async_vector_env():
    vec = gym.vector.AsyncVectorEnv([
        lambda: gym.make("mjformation/Formation-v0", scenario="wave_many",
                         overrides={"sim.steps": 5})] * 2, context="fork")
    try:
        obs, _ = vec.reset(seed=0)
        for _ in range(3):
            obs, rew, *_ = vec.step(vec.action_space.sample())
        assert obs.shape == (2, 97) and np.isfinite(rew).all()
    finally:
        vec.close()


@pytest.mark.render
def test_rgb_array_render():
    env = FormationEnv("wave_many", overrides=SHORT, render_mode="rgb_array",
                       render_width=160, render_height=120)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    env.close()


def _one_line_error(excinfo, *words):
    text = str(excinfo.value)
    assert "\n" not in text and all(w in text for w in words), text


def test_bad_arguments_fail_at_construction_with_one_line():
    with pytest.raises(mjf.ScenarioError) as exc:
        FormationEnv("no_such_scene")
    _one_line_error(exc, "no_such_scene")
    with pytest.raises(ValueError) as exc:
        FormationEnv("wave_many", max_obstacles=3)        # it has 5 obstacles
    _one_line_error(exc, "max_obstacles", "5 obstacle")
    with pytest.raises(mjf.ScenarioError) as exc:       # 3-D agents among 2-D obstacles
        FormationEnv("wave_many", overrides={"agents.dim": 3})
    _one_line_error(exc, "obstacles")
    sc = mjf.load_scenario("wave_none")
    odd = sc.replace(agents=dataclasses.replace(sc.agents, dynamics="unicycle"))
    with pytest.raises(ValueError) as exc:
        FormationParallelEnv(odd)
    _one_line_error(exc, "agents.dynamics", "unicycle")
    for kwargs, word in (({"sensing_range": -1.0}, "sensing_range"),
                         ({"contact_weight": -1}, "contact_weight"),
                         ({"max_neighbours": 1.5}, "max_neighbours"),
                         ({"render_mode": "human"}, "render_mode"),
                         ({"observation": "pixels"}, "observation"),
                         ({"safety_filter": "yes"}, "safety_filter")):
        with pytest.raises(ValueError) as exc:
            FormationEnv("wave_none", **kwargs)
        _one_line_error(exc, word)
    with pytest.raises(ValueError) as exc:
        FormationEnv(sc, overrides=SHORT)
    _one_line_error(exc, "overrides")


def test_missing_extra_is_one_line(monkeypatch):
    monkeypatch.setattr(_deps, "gymnasium", None)
    with pytest.raises(ImportError) as exc:
        FormationEnv("wave_none")
    _one_line_error(exc, "mjformation[rl]", "gymnasium")
    monkeypatch.setattr(_deps, "ParallelEnv", None)
    with pytest.raises(_deps.MissingExtraError) as exc:
        FormationParallelEnv("wave_none")
    _one_line_error(exc, "mjformation[rl]", "pettingzoo")


def test_random_policy_example_runs(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["random_policy.py", "--steps", "10", "--seeds", "1"])
    runpy.run_path(str(ROOT / "docs" / "examples" / "random_policy.py"), run_name="__main__")
    assert "contacts" in capsys.readouterr().out


def test_the_examples_of_docs_envs_md_and_the_readme_run():
    text = (ROOT / "docs" / "envs.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```python\n")[1:]]
    assert len(blocks) == 2
    readme = (ROOT / "README.md").read_text().split("## Learning environments", 1)[1]
    (example,) = re.findall(r"```py\n(.*?)```", readme.split("\n## ", 1)[0], re.S)
    space: dict = {}
    exec(compile(example, "README.md", "exec"), space)
    assert space["done"] and "safety_intervened" in space["info"]
    exec(compile(blocks[0], "docs/envs.md", "exec"), space)  # a whole filtered episode
    assert space["truncated"] and isinstance(space["info"]["safety_intervened"], bool)
    exec(compile(blocks[1], "docs/envs.md", "exec"), space)
    space["envs"].close()
