# The H-infinity controller in 3-D: 8 agents on the corners of a cube of side 1 fly through a
# field of spheres; every sphere is a bulky obstacle (eq. 26, charge spread over its surface,
# felt from the agent's surface). J is a 3-nearest-neighbour graph within a communication
# range of 2.5 whose links break beyond it.
name: hinf_3d
description: "H-inf in 3-D: a cube of 8 agents through a field of spheres (surface integral)"
sim: {timestep: 0.002, control_period: 0.002, duration: 30.0, seed: 0, plant: linear}
agents:
  count: 8
  dim: 3
  radius: 0.15
  dynamics: single_integrator
  max_input: 10.0
  max_velocity: 10.0
  velocity_gain: 1000.0
  initial: {kind: slots}
formation:
  shape: offsets
  offsets: [[-0.5, -0.5, -0.5], [0.5, -0.5, -0.5], [0.5, 0.5, -0.5], [-0.5, 0.5, -0.5],
            [-0.5, -0.5, 0.5], [0.5, -0.5, 0.5], [0.5, 0.5, 0.5], [-0.5, 0.5, 0.5]]
reference: {kind: straight, velocity: [0.6, 0.0, 0.0], start: [0.0, 0.0, 2.5], length: 100}
obstacles:
  - {kind: sphere, name: s0, center: [4.0, 0.9, 2.8], radius: 0.5}
  - {kind: sphere, name: s1, center: [6.5, -1.1, 2.0], radius: 0.6}
  - {kind: sphere, name: s2, center: [9.0, 0.2, 3.9], radius: 0.7}
  - {kind: sphere, name: s3, center: [11.0, -0.3, 1.0], radius: 0.5}
  - {kind: sphere, name: s4, center: [13.0, 1.3, 2.4], radius: 0.6}
  - {kind: sphere, name: s5, center: [15.0, -1.2, 3.2], radius: 0.5}
controller: hinf
hinf:
  drift: reference
  tracking_gain: 1.0
  coupling: {kind: knn, k: 3, range: 2.5, weight: 0.3}
  rho: 0.5
  delta: 2.0
  boundary_points: 600
render: {camera: follow, width: 640, height: 480, fps: 30, speed: 2.0, quality: fast, trail: 90}
