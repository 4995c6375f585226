# Duckietown autobot04 (shared data duckietown-autobot04): the recording's camera.yaml (fleet-default
# intrinsics, approximate mounting: pitch 21 deg, yaw 0) with pitch and yaw recalibrated from motion by
#   fgloc calibrate bev ../shared/data/duckietown-autobot04 --out configs/cameras/duckietown-autobot04.yaml
# -> pitch 18.50 +- 0.22 deg (correction -2.50), yaw 7.52 +- 0.48 deg (correction +7.52), 154/180 frame pairs.
# Height, roll and intrinsics are unchanged. Checked by python eval/calib_report.py (map paint alignment at GT
# poses, BEV lane width: 0.236 m near and far, map 0.21 m, so the metric scale is about 12 % large).
# Map building uses it (eval/mapping_duckietown.yaml); localisation uses duckietown-autobot04-rigid.yaml, whose
# intrinsics were fitted too (with this one run configs/duckietown.yaml with --set monitor.stale_frames=false).
model: pinhole
width: 640
height: 480
K: [294.5393, 0.0, 309.4071, 0.0, 296.5367, 228.7281, 0.0, 0.0, 1.0]
dist: [-0.22642, 0.032425, -0.0030998, 0.0002605, 0.0]
extrinsics: {x: 0.06, y: 0.0, z: 0.1, roll: 0.0, pitch: 0.3228539919016335, yaw: 0.13128937147064842}
