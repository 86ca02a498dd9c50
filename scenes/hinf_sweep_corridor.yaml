# The Fig. 5 sweep with bulky obstacles (eq. 26): the diamond of example 1 starts assembled and
# travels straight through a corridor between two 4 x 0.6 boxes (gap 2.6: 0.44 of clearance on
# each side of the diamond's bodies), so every agent senses the walls and the walls squeeze the
# shape. The charge rho of each box is spread over its boundary (1,000 points) and cut point by
# point at delta, so delta sets how much of each wall is felt. J = 0 for the reason given in
# hinf_sweep.yaml.
#   mjformation sweep scenes/hinf_sweep_corridor.yaml --grid hinf.rho=0.1,0.3,0.5,1 \
#       --grid hinf.delta=1,2,3,4 --plant linear
name: hinf_sweep_corridor
description: "H-inf Fig. 5 sweep with bulky obstacles: assembled diamond through a corridor"
sim: {timestep: 0.001, control_period: 0.002, duration: 28.0, seed: 0, plant: linear}
agents:
  count: 4
  dim: 2
  radius: 0.15
  dynamics: single_integrator
  max_input: 20.0
  max_velocity: 20.0
  velocity_gain: 2000.0
  initial: {kind: slots}
formation:
  shape: offsets
  offsets: [[-0.7071067811865476, 0.0], [0.0, 0.7071067811865476], [0.7071067811865476, 0.0], [0.0, -0.7071067811865476]]
reference: {kind: straight, velocity: [0.5, 0.0], start: [0.0, 0.0], length: 100}
obstacles:
  - {kind: box, name: left, center: [7.0, 1.6], half_sizes: [2.0, 0.3], height: 0.5}
  - {kind: box, name: right, center: [7.0, -1.6], half_sizes: [2.0, 0.3], height: 0.5}
controller: hinf
hinf:
  drift: reference
  tracking_gain: 1.0
  coupling: none
  rho: 0.5
  delta: 3.0
  cutoff: smooth          # tapered to 0 at delta (attribute iii); hard: eq. (24)'s jump
  boundary_points: 1000
  index_disturbance: exogenous
render: {camera: follow, width: 640, height: 480, fps: 30, speed: 2.0, quality: fast, trail: 90}
