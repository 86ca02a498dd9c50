# H-infinity paper, example 3 (Fig. 8): a trench too narrow for the square. The supervisor
# senses it ahead (gap guard: the free width between the walls, found by casting rays across the
# path, is smaller than the square's width plus a clearance), switches the square to a straight
# line along the motion, lets the line pass, and restores the square once every agent is clear
# of the walls and past them. Event-triggered, not timed.
name: hinf_example3
description: "H-inf paper example 3: square -> line -> square through a trench (sensed, not timed)"
sim: {timestep: 0.002, control_period: 0.002, duration: 32.0, seed: 0, plant: linear}
agents:
  count: 4
  dim: 2
  radius: 0.15
  dynamics: single_integrator
  max_input: 20.0
  max_velocity: 20.0
  velocity_gain: 1000.0
  initial: {kind: slots}
formation: {shape: square, spacing: 1.0}
reference: {kind: straight, velocity: [0.5, 0.0], start: [0.0, 0.0], length: 100}
obstacles:
  - {kind: trench, name: trench, center: [8.0, 0.0], direction: [1.0, 0.0], gap: 0.8, wall_length: 4.0, wall_thickness: 0.3, height: 0.6}
controller: hinf
hinf:
  drift: reference
  tracking_gain: 1.0
  coupling: {kind: switching, graphs: [ring, complete], period: 3.0}
  rho: 0.5
  delta: 3.0
  boundary_points: 1000
automaton:
  initial: square
  dwell: 2.0
  transition_time: 2.0
  events: [transform 1, transform 2]
  vertices:
    square: {}                                   # the scenario's formation
    line: {shape: line, spacing: 0.6, axis: [1.0, 0.0], assignment: nearest}
  edges:
    - from: square
      label: transform 1
      to: line
      guard: {gap: {lookahead: 3.0, clearance: 0.3, obstacle: trench}}
    - from: line
      label: transform 2
      to: square
      guard: {clear: {obstacle: trench, delta: 0.5, passed: true}}
render: {camera: follow, width: 640, height: 480, fps: 30, speed: 2.0, quality: fast, trail: 90}
