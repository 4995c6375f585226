# Simulator presets, 3 seeds each, 900 frames (30 s, about 150 m) of a lap, every back end.
# python eval/suite.py eval/suites/sim-presets.yaml --out results/suite-sim --publish docs/results/sim
name: simulator presets
jobs:
- name: sim-ideal-s0
  simulate:
    map: maps/rdw-practice
    conditions: ideal
    seed: 0
    route: lap-left
    max_frames: 900
  backends:
  - odometry
  - kalman
  - isam2
  - smooth
- name: sim-ideal-s1
  simulate:
    map: maps/rdw-practice
    conditions: ideal
    seed: 1
    route: lap-right
    max_frames: 900
  backends:
  - odometry
  - kalman
  - isam2
  - smooth
- name: sim-ideal-s2
  simulate:
    map: maps/rdw-practice
    conditions: ideal
    seed: 2
    route: lap-left
    max_frames: 900
  backends:
  - odometry
  - kalman
  - isam2
  - smooth
- name: sim-realistic-s0
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 0
    route: lap-left
    max_frames: 900
  backends:
  - odometry
  - kalman
  - isam2
  - smooth
- name: sim-realistic-s1
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 1
    route: lap-right
    max_frames: 900
  backends:
  - odometry
  - kalman
  - isam2
  - smooth
- name: sim-realistic-s2
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 2
    route: lap-left
    max_frames: 900
  backends:
  - odometry
  - kalman
  - isam2
  - smooth
- name: sim-hard-s0
  simulate:
    map: maps/rdw-practice
    conditions: hard
    seed: 0
    route: lap-left
    max_frames: 900
  backends:
  - odometry
  - kalman
  - isam2
  - smooth
- name: sim-hard-s1
  simulate:
    map: maps/rdw-practice
    conditions: hard
    seed: 1
    route: lap-right
    max_frames: 900
  backends:
  - odometry
  - kalman
  - isam2
  - smooth
- name: sim-hard-s2
  simulate:
    map: maps/rdw-practice
    conditions: hard
    seed: 2
    route: lap-left
    max_frames: 900
  backends:
  - odometry
  - kalman
  - isam2
  - smooth
