"""The closed loop: observe -> controller -> command -> plant, once per control period.

``run`` is the one entry point every tool uses (CLI, compare, sweep, campaigns, tests):

    obs_k = (p_k, v_k, slots r_k, obstacles at t_k, automaton mode)
    u_k   = controller(obs_k)                 (held for the control period)
    x_k+1 = plant(x_k, u_k)                   (linear map or MuJoCo substeps)

A failure mid-run keeps what was computed: on a PhysicsError, an exception from the
controller, or Ctrl-C, the trajectory up to the last completed step is returned (and written
when ``out_dir`` is given) with ``termination`` saying what happened; ``run`` then re-raises
PhysicsError / KeyboardInterrupt so callers (the CLI) can report it, after the outputs exist.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mjformation.controllers import Controller, controller_class
from mjformation.core.config import Scenario
from mjformation.core.dynamics import agent_model
from mjformation.core.errors import MjformationError, PhysicsError, ScenarioError
from mjformation.core.trajectory import Trajectory, TrajectoryLogger
from mjformation.core.types import FALLBACK, VELOCITY, Command, ControlSetup, Observation, SolveInfo
from mjformation.formation.reference import make_reference
from mjformation.metrics import compute_metrics
from mjformation.scenario.initial import check_initial_state, initial_state
from mjformation.scenario.obstacles import obstacles_from_configs
from mjformation.sim.plants import LinearPlant, MujocoPlant, Plant


@dataclass
class RunResult:
    """trajectory; metrics (the metrics.json dict); out_dir (None if nothing was written);
    files: what was written; error: the exception that stopped the run early, if any."""

    trajectory: Trajectory
    metrics: dict[str, Any]
    out_dir: Path | None = None
    files: list[Path] = field(default_factory=list)
    error: BaseException | None = None


def _with_plant(scenario: Scenario, plant: str | None) -> Scenario:
    if plant is None or plant == scenario.sim.plant:
        return scenario
    if plant not in ("mujoco", "linear"):
        raise ScenarioError("must be mujoco or linear", "<cli>", "--plant", plant)
    sc = scenario.replace(sim=dataclasses.replace(scenario.sim, plant=plant))
    check_initial_state(sc)
    return sc


def make_run_controller(scenario: Scenario, controller: str | Controller | None) -> Controller:
    """The controller instance for a run: by name with the scenario's parameters for it."""
    if isinstance(controller, Controller):
        return controller
    name = controller or scenario.controller
    from mjformation.scenario.load import validate_controller_params

    params = validate_controller_params(name, scenario.params_for(name), scenario.source)
    return controller_class(name)(params)


def _fallback_command(model, vel: np.ndarray, kind: str, message: str) -> Command:
    """Brake: a = -v / dt clipped (acceleration) or v = 0 (velocity), recorded as fallback."""
    if kind == VELOCITY:
        u = np.zeros_like(vel)
    else:
        u = np.clip(-vel / model.dt, -model.max_input, model.max_input)
    return Command(u=u, kind=kind, info=SolveInfo(status=FALLBACK, fallback=True,
                                                  message=message))


def run(scenario: Scenario, controller: str | Controller | None = None, plant: str | None = None,
        out_dir: str | Path | None = None, video: bool | None = None, progress: bool = False,
        plots: bool = True) -> RunResult:
    """Run ``scenario`` closed loop and return (and optionally write) the result.

    Args:
        scenario: a validated scenario; controller: a name (parameters from the scenario's
        section of that name) or an instance, default the scenario's; plant: ``mujoco`` or
        ``linear`` (default scenario.sim.plant); out_dir: run folder to write metrics.json,
        trajectory.npz, plots and video.mp4 into; video: render the MP4 (default
        scenario.render.enabled, only with out_dir); progress: show a progress bar.
    """
    scenario = _with_plant(scenario, plant)
    ctrl = make_run_controller(scenario, controller)
    name = controller if isinstance(controller, str) else (ctrl.name or scenario.controller)
    if scenario.agents.dynamics not in ctrl.dynamics:
        raise ScenarioError(f"controller {name!r} drives {', '.join(ctrl.dynamics)} agents",
                            scenario.source, "agents.dynamics", scenario.agents.dynamics)
    sim = scenario.sim
    dt, n_steps = sim.control_period, sim.steps
    obstacle_cfgs = scenario.obstacles
    obstacles = obstacles_from_configs(obstacle_cfgs, scenario.agents.dim)
    moving = any(np.any(ob.velocity) for ob in obstacles)
    p0, v0 = initial_state(scenario)
    reference = make_reference(scenario, p0)
    model = agent_model(scenario.agents, dt)

    def preview(k: int):
        return reference.at_step(k, dt)

    setup = ControlSetup(model=model, obstacles=tuple(obstacles), preview=preview,
                         n_steps=n_steps, seed=sim.seed, scenario=scenario,
                         time_unit=reference.time_unit, initial_positions=p0,
                         initial_velocities=v0)
    wall0 = time.perf_counter()  # the run's wall time includes the controller's set-up
    ctrl.reset(setup)
    # after reset: a thesis variant decides its disturbance in its pre-run (Algorithm 2.1)
    noise = ctrl.plant_velocity_noise()
    noise = sim.velocity_noise if noise is None else noise
    plant_obj: Plant
    if sim.plant == "linear":
        plant_obj = LinearPlant(ctrl.linear_model(model), noise, sim.seed)
    else:
        from mjformation.scene.builder import build_scene

        scene = build_scene(scenario, obstacles, initial_positions=p0)
        plant_obj = MujocoPlant(scene, model, sim.substeps, noise, sim.seed)
    plant_obj.reset(p0, v0)

    supervisor = None
    if scenario.automaton is not None:
        from mjformation.formation.automaton import build_supervisor

        supervisor = build_supervisor(scenario, obstacles, dt)

    log = TrajectoryLogger(n_steps, model.n_agents, model.dim, dt, ctrl.command_kind)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_steps, desc=f"{scenario.name} [{name}, {sim.plant}]", unit="step",
                   leave=False, dynamic_ncols=True)
    termination, message, error = "completed", "", None
    k = 0
    try:
        for k in range(n_steps + 1):
            t = k * dt
            pos, vel = plant_obj.state()
            ref = reference.at_step(k, dt)
            mode, active, neighbours = "", None, None
            obs_now = [ob.at_time(t) for ob in obstacles] if moving else obstacles
            if supervisor is not None:
                out = supervisor.update(k, t, pos, vel, obs_now, ref)
                ref, mode, active, neighbours = out.reference, out.mode, out.active, \
                    out.neighbours
                log.events.extend(out.events)
            log.state(k, t, pos, vel, ref, mode, active)
            if k == n_steps:
                break
            obs = Observation(step=k, t=t, positions=pos, velocities=vel, reference=ref,
                              obstacles=obs_now, mode=mode, active=active, neighbours=neighbours)
            c0 = time.perf_counter()
            cmd = ctrl(obs)
            ctime = time.perf_counter() - c0
            u = np.asarray(cmd.u, float)
            if u.shape != pos.shape or not np.isfinite(u.sum()):
                cmd = _fallback_command(model, vel, ctrl.command_kind,
                                        f"controller returned an unusable command "
                                        f"(shape {u.shape}, finite={np.all(np.isfinite(u))})")
            log.command(k, cmd, ctime)
            report = plant_obj.step(cmd.u, cmd.kind, k)
            log.contacts(k, report.agent_obstacle, report.agent_agent)
            if bar is not None:
                bar.update(1)
    except PhysicsError as exc:
        termination, message, error = "physics_error", str(exc), exc
    except KeyboardInterrupt as exc:
        termination, message, error = "interrupted", f"interrupted at control step {k}", exc
    except MjformationError as exc:
        termination, message, error = "error", str(exc), exc
    except Exception as exc:  # a controller bug: keep the partial run, then report it
        termination, message, error = "error", f"{type(exc).__name__}: {exc} (step {k})", exc
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0
    traj = log.trajectory(termination, message)
    metrics = compute_metrics(traj, obstacles, scenario.agents.radius, scenario=scenario.name,
                              controller=name, plant=sim.plant, wall_time=wall)
    extra = getattr(ctrl, "run_metrics", None)
    if callable(extra):
        metrics.update(extra(traj))
    result = RunResult(traj, metrics, error=error)
    if out_dir is not None:
        from mjformation.outputs.run_folder import write_outputs

        want_video = scenario.render.enabled if video is None else video
        result.out_dir = Path(out_dir)
        result.files = write_outputs(result, scenario, obstacles, Path(out_dir), want_video,
                                     plots=plots, supervisor=supervisor)
    if isinstance(error, (PhysicsError, KeyboardInterrupt)):
        error.result = result  # callers that catch it still get the partial run
        raise error
    if error is not None and not isinstance(error, MjformationError):
        raise error
    return result
