# Issues 6 and 7: whole laps of the shipped map, realistic preset with the imprecise map, 10 seeds,
# the paper's Kalman fusion vs online iSAM2 vs batch smoothing; the simulated kart's config (shadows divided out).
# python eval/suite.py eval/suites/sim-10seeds.yaml --out results/suite-10seeds --publish docs/results/sim-10seeds
name: 10 seeds, whole laps, realistic + imprecise map
jobs:
- name: lap-realistic-imprecise-s0
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 0
    route: lap-left
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
- name: lap-realistic-imprecise-s1
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 1
    route: lap-right
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
- name: lap-realistic-imprecise-s2
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 2
    route: lap-left
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
- name: lap-realistic-imprecise-s3
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 3
    route: lap-right
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
- name: lap-realistic-imprecise-s4
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 4
    route: lap-left
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
- name: lap-realistic-imprecise-s5
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 5
    route: lap-right
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
- name: lap-realistic-imprecise-s6
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 6
    route: lap-left
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
- name: lap-realistic-imprecise-s7
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 7
    route: lap-right
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
- name: lap-realistic-imprecise-s8
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 8
    route: lap-left
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
- name: lap-realistic-imprecise-s9
  config: configs/sim-kart.yaml
  simulate:
    map: maps/rdw-practice
    conditions: realistic
    seed: 9
    route: lap-right
    imprecise_map: true
  backends:
  - kalman
  - isam2
  - smooth
