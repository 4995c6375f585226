# Real recordings (shared data), every back end. Run through eval/realdata.py, which first writes the
# recordings this suite reads into ${FGLOC_REALDATA_TMP} (default /tmp/fgloc-realdata):
#   duckietown-autobot04-cal   the Duckietown run with the calibrated camera (tools/with_camera.py)
#   duckietown-autobot04-h089  the same with the camera height x 0.21/0.236 (BEV lane-width correction)
#   duckietown-autobot04-rigid the camera with fitted intrinsics (configs/cameras/duckietown-autobot04-rigid.yaml)
# Scoring excludes GT poses with y < 0 (a watchtower error, see ../shared/data/README.md).
# duckietown-seed1/2: the same as duckietown with another VO RANSAC seed (odometry.seed): whether the
# result holds up, or the run is one lucky sample.
# KITTI has no map: its odometry drift is measured by eval/realdata.py directly (fgloc.odometry.drift).
name: real data
jobs:
- name: duckietown
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-cal
  config: configs/duckietown.yaml
  eval: {exclude_y_below: 0.0}
  backends: [odometry, kalman, isam2, smooth]
- name: duckietown-h089
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-h089
  config: configs/duckietown.yaml
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
- name: duckietown-seed1
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-cal
  config: configs/duckietown.yaml
  set: [odometry.seed=1]
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
- name: duckietown-seed2
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-cal
  config: configs/duckietown.yaml
  set: [odometry.seed=2]
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
- name: duckietown-rigid
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-rigid
  config: configs/duckietown.yaml
  eval: {exclude_y_below: 0.0}
  backends: [odometry, kalman, isam2, smooth]
- name: duckietown-rigid-seed1
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-rigid
  config: configs/duckietown.yaml
  set: [odometry.seed=1]
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
- name: duckietown-rigid-seed2
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-rigid
  config: configs/duckietown.yaml
  set: [odometry.seed=2]
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
