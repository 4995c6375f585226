# Duckietown autobot04 (shared data duckietown-autobot04): the recording's camera.yaml (fleet-default
# intrinsics, approximate mounting: pitch 21 deg, yaw 0) recalibrated from the images alone, intrinsics too, by
#   fgloc calibrate bev ../shared/data/duckietown-autobot04 --intrinsics --out configs/cameras/duckietown-autobot04-rigid.yaml
# (vanishing point of motion, then focal length, principal point, k1, k2 and roll from the rigidity of the
# ground motion, fgloc/rigidity.py, then the vanishing point again). Height and p1, p2 are unchanged.
# Checked by python eval/calib_report.py --camera THIS_FILE (map paint at GT poses: contrast 32.9 grey levels, 27.6 with the
# fleet intrinsics; BEV lane width 0.222 m near and far, map 0.21 m: the metric scale is ~6 % large, 12 %
# with the fleet intrinsics; the height is left as given). The localisation camera of configs/duckietown.yaml
# (eval/realdata.py rows duckietown: with the capture clock, iSAM2 heading MAE 0.128 rad, max error 0.26 m over
# 9 seed runs, against 0.139 / 0.39 with the vanishing-point camera); map building fails with it (README,
# Duckietown): the vanishing-point-only configs/cameras/duckietown-autobot04.yaml builds the map.
# The command's own record:
# fgloc calibrate bev ../shared/data/duckietown-autobot04 --intrinsics: mounting pitch/yaw from the vanishing point of motion
# rigidity fit on 377 frame pairs, 8745 ground tracks: median residual 1.28 -> 1.19 px
#   before fx 294.5 cx 309.4 cy 228.7 k1 -0.2264 k2 +0.0324 pitch 18.49 roll +0.00 deg
#   after  fx 349.7 cx 324.1 cy 249.3 k1 -0.2159 k2 +0.0263 pitch 20.55 roll +1.54 deg
#   std    fx 1.4 cx 1.0 cy 0.9 k1 0.0020 k2 0.0007 pitch 0.11 roll 0.06 deg
# correction pitch -1.462 deg, yaw +1.561 deg (164/196 frame pairs)
model: pinhole
width: 640
height: 480
K: [349.6941817625457, 0.0, 324.0789542806475, 0.0, 352.0656111733323, 249.30300319099737, 0.0, 0.0, 1.0]
dist: [-0.21589145975118917, 0.026269594926661255, -0.0030998, 0.0002605, 0.0]
extrinsics: {x: 0.06, y: 0.0, z: 0.1, roll: 0.026917621909298816, pitch: 0.3409872546309541, yaw: 0.027248333586853163}
