# The PF's observed-paint term (pf.observed_weight, 0.3 by default) against none, iSAM2: the simulator
# presets' 9 recordings (seeds 0-2, as eval/suites/sim-presets.yaml) and seeds 3-5 of realistic and hard.
# python eval/suite.py eval/suites/sim-observed-paint.yaml --out results/suite-observed-paint --publish docs/results/sim-observed-paint
# (each recording is rendered once per swept value; about 25 minutes on two cores)
name: the observed-paint term on the simulator
jobs:
- name: sim-ideal-s0
  simulate: {map: maps/rdw-practice, conditions: ideal, seed: 0, route: lap-left,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-ideal-s1
  simulate: {map: maps/rdw-practice, conditions: ideal, seed: 1, route: lap-right,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-ideal-s2
  simulate: {map: maps/rdw-practice, conditions: ideal, seed: 2, route: lap-left,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-realistic-s0
  simulate: {map: maps/rdw-practice, conditions: realistic, seed: 0, route: lap-left,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-realistic-s1
  simulate: {map: maps/rdw-practice, conditions: realistic, seed: 1, route: lap-right,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-realistic-s2
  simulate: {map: maps/rdw-practice, conditions: realistic, seed: 2, route: lap-left,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-hard-s0
  simulate: {map: maps/rdw-practice, conditions: hard, seed: 0, route: lap-left, max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-hard-s1
  simulate: {map: maps/rdw-practice, conditions: hard, seed: 1, route: lap-right,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-hard-s2
  simulate: {map: maps/rdw-practice, conditions: hard, seed: 2, route: lap-left, max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-realistic-s3
  simulate: {map: maps/rdw-practice, conditions: realistic, seed: 3, route: lap-right,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-realistic-s4
  simulate: {map: maps/rdw-practice, conditions: realistic, seed: 4, route: lap-left,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-realistic-s5
  simulate: {map: maps/rdw-practice, conditions: realistic, seed: 5, route: lap-right,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-hard-s3
  simulate: {map: maps/rdw-practice, conditions: hard, seed: 3, route: lap-right,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-hard-s4
  simulate: {map: maps/rdw-practice, conditions: hard, seed: 4, route: lap-left, max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
- name: sim-hard-s5
  simulate: {map: maps/rdw-practice, conditions: hard, seed: 5, route: lap-right,
    max_frames: 900}
  backends: [isam2]
  sweep:
    pf.observed_weight: [0.0, 0.3]
