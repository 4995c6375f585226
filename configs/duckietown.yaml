# fgloc pipeline config for the Duckiebot (shared data duckietown-autobot04), a robot about 1/10 of a car.
# Use it with the calibrated camera (the recording's own camera.yaml holds the fleet-default intrinsics and mounting):
#   fgloc localize ../shared/data/duckietown-autobot04 --config configs/duckietown.yaml \
#       --camera-file configs/cameras/duckietown-autobot04-rigid.yaml --backend isam2 --out /tmp/duck-isam2
# or a recording copy that points at it (for `smooth`, `odometry` and the suite):
#   python tools/with_camera.py ../shared/data/duckietown-autobot04 configs/cameras/duckietown-autobot04-rigid.yaml \
#       --out /tmp/duck-rigid
# With the vanishing-point-only camera (configs/cameras/duckietown-autobot04.yaml, fleet intrinsics: the one map
# building uses) add --set monitor.stale_frames=false --set backend.odometry_fallback_window=0 (see below).
# Every length is the kart default (configs/default.yaml) scaled to the robot unless a comment says why not;
# keys not given keep their defaults.
bev:
  x_min: 0.12        # the lowest image row meets the ground about 0.12 m ahead (camera 0.10 m high, pitch 18.5 deg)
  x_max: 0.60        # beyond ~0.6 m a BEV pixel of 2 mm is smeared over less than one image row
  y_max: 0.30        # the robot's lane (0.21 m) and the neighbour lane's centre tape
  resolution: 0.002
lanes:
  preset: duckietown
  close_px: 11       # bridges 40 % of the gaps between the yellow centre dashes: the map's dashes (7.7 cm pitch) are not
                     # the tape's (6.5-7 cm), and matched dash to dash they dragged the PF back into a lost run (odometry.seed=2)
odometry:
  frontend: orb      # fgloc odometry on the real floor: after 15 s ORB has turned 183 deg (GT 179), lk 228
  max_translation: 0.15
  keyframe_distance: 0.1
  keyframe_angle: 0.2
  restart_after_gap: false  # the 0.8 / 0.97 s stalls are followed by 3 stale frames consecutive to the one before (fgloc/stamps.py): VO chains through them (a restart lost the run: lateral MAE 0.67 m)
  pitch_monitor: false  # the keyframe-pitch estimate sits +6 deg off on this camera (BEV motion not rigid): it would "correct" the pitch by 12 deg
pf:
  paint_classes:     # white (and red) and yellow scored apart (the map's labels.png): in one binary mask the robot's lane
                     # and the oncoming one are mirror images, and every lost run settled on that parallel line 0.26-0.29 m
                     # north (README, real recordings)
  - {colours: [white, red], labels: [1, 3]}
  - {colours: [yellow], labels: [2]}
  n_particles: 400   # with 200 and temperature 0.02 the cloud collapses to a line (rank-deficient covariance)
  temperature: 0.05
  converged_spread_m: 0.05
  fuse_max_spread_m: null  # fuse every cloud, dense ones too: with the kart's rule scaled (0.05 m) the run went from
                           # 2.9 to 4.6 cm lateral MAE, max 0.42 -> 0.64 m (eval/realdata.py), the cloud is often wider
  blur_m: 0.005
  chamfer_truncate_m: 0.2  # a stop line 0.2 m off still pulls the cloud (0.05: no gradient, the PF ran past stop lines 0.2-0.7 m behind)
  observed_weight: 0.0  # no observed-paint term: the masks hold bright things no map paint explains, and at 0.3 the
                       # vanishing-point camera lost 1 of 9 seed runs, at 1.0 the rigid one 9 of 15 (README, real recordings)
  motion_noise_min: [0.005, 0.003, 0.01]
  failed_step_sigma: [0.015, 0.005, 0.03]
  multimodal_separation_m: 0.1
  recovery_sigma: [0.03, 0.1]
  gap_sigma: [0.1, 0.05, 0.05]  # the bridge over the 0.92 s stall (the robot drives ~0.37 m in it): the kart's 0.5 m along the road
                                # and 0.2 m across (a Duckietown lane is 0.21 m) spread the cloud over the look-alike straight
                                # after it; over 15 VO x PF seed runs the error at 9-10.6 s went 0.14-0.99 m (5 over 0.25) ->
                                # 0.20-0.24 m (the GT's own segment-start flaw), max error 0.23-0.99 -> 0.23-0.24 m
                                # (eval/realdata.py, rows duckietown-seeds and duckietown-heldout-seeds); the kart's / 10,
                                # [0.05, 0.02, 0.05], holds all 15 too (heading 0.128, longitudinal RMSE 0.057 m; these 0.127, 0.055)
kalman:
  accel_sigma: 0.2
  gate_chi2: null      # the paper's filter: with this config's tight pose sigmas the gate rejected good fixes
  pose_sigma: [0.002, 0.002, 0.01]
  init_speed_sigma: 0.3
backend:
  keyframe_distance: 0.03
  measurement_floor_xy: 0.002
  odometry_floor_xy: 0.0002
  odometry_fallback_xy: 0.01
  gate_reset_after: 5  # 0.2 s of PF poses that agree with each other outside the gate: the graph is the lost one
                       # (30: the graph stayed 0.3-0.4 m behind a right PF for 1 s after the first corner)
  odometry_fallback_window: 0.3  # guess across the 0.75 s gap after the first stall with the mean of 0.3 s of VO steps, not
                                 # the last one's yaw rate (it turned the graph 35 deg where the robot turned 8): first-turn
                                 # error 0.16-0.29 -> 0.10-0.16 m over 9 seed runs. Needs the capture clock: with stale
                                 # frames' stamps as given (the vanishing-point camera's rows) it lost 5 of 9 runs
mapping:
  resolution: 0.005
monitor:
  stale_frames: true  # re-time the 3 stale frames after each of the two stalls (fgloc/stamps.py). With the camera of
                      # fitted intrinsics and backend.odometry_fallback_window: 9 of 9 VO x PF seed runs hold, iSAM2
                      # heading MAE 0.128 against 0.136 rad, max error 0.26 against 0.35 m on average (eval/realdata.py,
                      # rows duckietown-seeds / duckietown-noclock-seeds, both off); with the vanishing-point camera 3 of 9
                      # are lost (duckietown-vp-clock-seeds): off there
  detect_occluders: false  # the plain dark floor reads as "occluded" on 79 of 816 frames; with the check: kalman lost, isam2 lateral MAE 4.9 cm; without: 3.0 / 3.0 cm
