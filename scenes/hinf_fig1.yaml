# The paper's Fig. 1 as a run: a hybrid multi-agent system firing all six events in order,
# form -> transform 1 -> split -> unite -> transform 2 -> dismiss, each by a guard on what the
# agents see (time, region, sensing an obstacle, having passed it, time in the vertex). At the
# split the two sub-groups leave the common reference and follow their own paths round the
# rock (waypoints above and below it); the unite blends them back onto the common one.
name: hinf_fig1
description: "H-inf Fig. 1 showcase: form, transform 1, split, unite, transform 2, dismiss"
sim: {timestep: 0.002, control_period: 0.004, duration: 46.0, seed: 3, plant: linear}
agents:
  count: 6
  dim: 2
  radius: 0.15
  dynamics: single_integrator
  max_input: 10.0
  max_velocity: 10.0
  velocity_gain: 1000.0
  initial: {kind: random, low: -2.0, high: 2.0}
formation: {shape: circle, radius: 1.0}
reference: {kind: straight, velocity: [0.5, 0.0], start: [0.0, 0.0], length: 100}
obstacles:
  - {kind: cylinder, name: rock, center: [12.0, 0.0], radius: 0.6, height: 0.8}
controller: hinf
hinf:
  drift: reference
  tracking_gain: 1.0
  dismissed: follow
  rho: 0.5
  delta: 2.0
automaton:
  initial: scattered
  dwell: 2.0
  transition_time: 2.0
  events: [form, transform 1, split, unite, transform 2, dismiss]
  vertices:
    scattered: {shape: none}
    ring: {shape: circle, radius: 1.0, assignment: nearest}
    column: {shape: line, spacing: 0.6, axis: [1.0, 0.0], assignment: nearest}
    pair:  # the split: each sub-group its own line and its own path around the rock
      groups:
        - {agents: [0, 1, 2], shape: line, spacing: 0.6, axis: [1.0, 0.0], center_offset: [0.0, 1.6], assignment: nearest,
           reference: {kind: waypoints, points: [[7.0, 1.0], [10.0, 2.2], [14.0, 2.2], [17.0, 1.0]], speed: 0.5}}
        - {agents: [3, 4, 5], shape: line, spacing: 0.6, axis: [1.0, 0.0], center_offset: [0.0, -1.6], assignment: nearest,
           reference: {kind: waypoints, points: [[7.0, -1.0], [10.0, -2.2], [14.0, -2.2], [17.0, -1.0]], speed: 0.5}}
    block: {shape: grid, columns: 3, spacing: 0.8, assignment: nearest}
    wide: {shape: circle, radius: 1.4, assignment: nearest}
    free: {shape: none}
  edges:
    - {from: scattered, label: form, to: ring, guard: {time: 1.0}}
    - {from: ring, label: transform 1, to: column, guard: {region: {box: {low: [4.0, -5.0], high: [100.0, 5.0]}}}}
    - {from: column, label: split, to: pair, guard: {sense: {obstacle: rock, delta: 3.0}}}
    - {from: pair, label: unite, to: block, guard: {clear: {obstacle: rock, delta: 1.0, passed: true}}}
    - {from: block, label: transform 2, to: wide, guard: {after: 4.0}}
    - {from: wide, label: dismiss, to: free, guard: {region: {box: {low: [21.0, -5.0], high: [100.0, 5.0]}}}}
render: {camera: follow, width: 640, height: 480, fps: 30, speed: 2.0, quality: fast, trail: 90}
