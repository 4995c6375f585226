# Pose-graph noise for fgloc build-map on the simulated kart laps (eval/bench_mapping.py loads it):
#   OMP_NUM_THREADS=1 python eval/bench_mapping.py --keep /tmp/fgloc-mapping/built30 --localize 900
# Calibrated on the 3 realistic laps of the bench (seed 1) against ground truth; the bench prints the table.
# Odometry: the keyframe VO's heading error hardly grows with distance (0.11 deg over one 0.47 m node
# step, 0.23 deg over 81 m): as a per-step random walk that is ~0.0002 rad a step, not the 0.002 rad
# floor of the default, which let the closures rotate whole laps. The xy sigma (0.02 m/m) already matches
# (15 cm over 81 m measured 16 / 13 cm long / lat).
# Closures: verified relative poses are off by 7 cm median, 31 cm p95 against GT, and a closure every 4 m
# from 24 m submaps shares most of its paint with its neighbours (6-fold overlap): their errors are not
# independent, so the closure std is the single-closure error x sqrt(6).
mapping:
  odometry_sigma_yaw_per_m: 0.0005
  odometry_sigma_floor: [0.005, 0.0002]
  closure_sigma: [0.3, 0.05]
# The simulated laps have shadows: divide them out of the lane masks as configs/sim-kart.yaml does (without
# it the seed-3 laps lose a stretch of paint and the first lap crossing gets no closure).
lanes:
  shading_window_px: 60
