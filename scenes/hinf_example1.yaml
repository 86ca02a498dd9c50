# H-infinity paper, example 1 (Figs. 2-4): 4 agents form the diamond-square of side 1 while the
# paper's group motion f = diag(-0.1, 0.1) x + (cos 0.4t, sin 0.25t) carries them past two point
# obstacles (delta = 3, rho = 0.5); J switches between the ring J1 and the complete graph J2.
# The paper's phi weights (S_a = 8.1, L_a = 0.31, S_r = 0.69, L_r = 0.3) give a pair gain of
# 76.6 1/s, so the sampled loop needs a short control period (dt * 306 1/s < 2): 2 ms.
name: hinf_example1
description: "H-inf paper example 1: diamond of 4, paper drift, switching J, two point obstacles"
sim: {timestep: 0.001, control_period: 0.002, duration: 12.0, seed: 0, plant: linear}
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
# A_12 = (s, s), A_13 = (2s, 0), A_14 = (s, -s), ... with s = sqrt(2)/2: slot offsets
formation:
  shape: offsets
  offsets: [[-0.7071067811865476, 0.0], [0.0, 0.7071067811865476], [0.7071067811865476, 0.0], [0.0, -0.7071067811865476]]
reference: {kind: static, position: [0.0, 0.0]}
obstacles:
  - {kind: point, name: star1, center: [5.50, 5.00]}
  - {kind: point, name: star2, center: [-0.82, 15.90]}
controller: hinf
hinf:
  S_a: 8.1
  L_a: 0.31
  S_r: 0.69
  L_r: 0.3
  drift: paper
  coupling: {kind: switching, graphs: [ring, complete], period: 3.0}
  rho: 0.5
  delta: 3.0
  obstacle_model: auto     # point obstacles by eq. (25), bulky ones by eq. (26)
render: {camera: top, width: 640, height: 480, fps: 30, speed: 1.0, quality: fast, trail: 360}
