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
# Straights: a match ambiguous only along parallel lines still pins the laps across the road and in heading
# (a slide closure, 12 per seed); the recording's ends (3 laps: the end is the start) get one-sided submaps,
# closed by line continuation where ICP finds too little shared paint (fitness 0.44-0.49). Against neither
# (seed 1 / 3): start-anchored node error median 10.1 -> 9.0 / 8.3 -> 6.5 cm, max 22.7 -> 18.6 / 19.3 -> 14.9 cm,
# start-anchored paint p95 8.2 -> 8.0 / 10.0 -> 6.3 cm, fresh lap after the first 6 s on the start-anchored map
# 5.5 -> 3.7 / 7.8 -> 6.1 cm (PF seed 0).
  slide_closures: true
  end_keyframes: true
  continuation_radius_m: 4.0
# With 8 hand-marked points the closures are weighted across the paint (their error there: 1 cm median, 8 cm
# along): 8-point map's lateral offset from the true map along a fresh lap 0.76 -> 0.67 cm (seed 1),
# 0.96 -> 0.64 cm (seed 3), fresh lap after 6 s 1.24 -> 1.14 cm (seed 1, 5 PF seeds). Not in the start-anchored
# solve: there seed 1's place-bound across errors (-16 cm at lap crossing 1) bend the map (paint p95 8.0 -> 16.0 cm).
  closure_sigma_across_points: 0.05
# The simulated laps have shadows: divide them out of the lane masks as configs/sim-kart.yaml does (without
# it the seed-3 laps lose a stretch of paint and the first lap crossing gets no closure).
lanes:
  shading_window_px: 60
