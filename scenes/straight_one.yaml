# thesis straight line, centre velocity (0.2, 0.2) per step; one obstacle(s) as cylinders (thesis section 4).
# Consistent time base: one thesis step = 0.5 s = one control period, so the
# reference velocity is the true derivative. See docs/thesis.md.
name: straight_one
description: thesis straight, one obstacle, 5 agents in a circle of radius 7
sim: {timestep: 0.01, control_period: 0.5, steps: 200, seed: 0, plant: mujoco}
agents:
  count: 5
  dim: 2
  radius: 0.5
  max_input: 10.0
  max_velocity: 5.0
  initial: {kind: circle, radius: 2.0}
formation: {shape: circle, radius: 7}
reference: {kind: straight, time_unit: 0.5}
obstacles:
  - {kind: cylinder, name: obstacle0, center: [15, 15], radius: 7, height: 2.0, margin: 1.0}
controller: clf_cbf  # avoids the obstacles (lqr ignores them: a run with contacts)
render: {camera: top, width: 640, height: 480, fps: 30, speed: 4.0, quality: fast}
