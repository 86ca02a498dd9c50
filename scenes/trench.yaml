# A trench across the path: 4 agents in a line along the motion pass through its gap.
name: trench
description: trench of gap 2.4 across a straight path; 4 agents in a line along the motion
sim: {timestep: 0.01, control_period: 0.1, steps: 300, seed: 0, plant: mujoco}
agents:
  count: 4
  dim: 2
  radius: 0.3
  max_input: 4.0
  max_velocity: 3.0
  initial: {kind: slots}
formation: {shape: line, spacing: 1.2, axis: [1.0, 0.0]}
reference: {kind: straight, time_unit: 1.0, velocity: [0.8, 0.0], start: [-10.0, 0.0]}
obstacles:
  - {kind: trench, name: trench, center: [5.0, 0.0], direction: [1.0, 0.0], gap: 2.4, wall_length: 4.0, wall_thickness: 3.0, height: 1.5, margin: 0.2}
controller: lqr
render: {camera: top, width: 640, height: 480, fps: 30, speed: 1.0, quality: fast}
