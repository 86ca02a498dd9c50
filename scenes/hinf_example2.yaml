# H-infinity paper, example 2 (Figs. 6-7): a rectangle stands in the path; the bulky-obstacle
# function (26) (the charge rho spread uniformly over the boundary, 2,000 quadrature points)
# steers the diamond of 4 around it and the formation is kept. The group motion here is the
# scenario reference (straight line, slot feed-forward plus a tracking gain).
name: hinf_example2
description: "H-inf paper example 2: diamond of 4 around a rectangle with the surface integral (26)"
sim: {timestep: 0.001, control_period: 0.002, duration: 24.0, seed: 0, plant: linear}
agents:
  count: 4
  dim: 2
  radius: 0.15
  dynamics: single_integrator
  max_input: 20.0
  max_velocity: 20.0
  velocity_gain: 2000.0
  initial:
    kind: explicit
    positions: [[-1.2, -1.1], [-2.0, 3.8], [5.3, 2.0], [4.2, 2.0]]
formation:
  shape: offsets
  offsets: [[-0.7071067811865476, 0.0], [0.0, 0.7071067811865476], [0.7071067811865476, 0.0], [0.0, -0.7071067811865476]]
reference: {kind: straight, velocity: [0.5, 0.0], start: [0.0, 0.0], length: 100}
obstacles:
  - {kind: box, name: rect, center: [7.0, 0.6], half_sizes: [0.5, 0.7]}
controller: hinf
hinf:
  drift: reference
  tracking_gain: 1.0
  coupling: {kind: switching, graphs: [ring, complete], period: 3.0}
  rho: 2.0
  delta: 3.0
  obstacle_model: auto
  boundary_points: 2000
render: {camera: follow, width: 640, height: 480, fps: 30, speed: 2.0, quality: fast, trail: 90}
