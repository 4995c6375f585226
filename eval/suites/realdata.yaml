# Real recordings (shared data), every back end. Run through eval/realdata.py, which first writes the
# recordings this suite reads into ${FGLOC_REALDATA_TMP} (default /tmp/fgloc-realdata):
#   duckietown-autobot04-rigid the Duckietown run with the calibrated camera whose intrinsics were fitted too
#                              (configs/cameras/duckietown-autobot04-rigid.yaml: the localisation camera)
#   duckietown-autobot04-cal   the same with the vanishing-point-only camera (configs/cameras/duckietown-autobot04.yaml,
#                              fleet intrinsics: the map-building camera)
#   duckietown-autobot04-h089  the vanishing-point camera with its height x 0.21/0.236 (BEV lane-width correction)
# Scoring excludes GT poses with y < 0 (a watchtower error, see ../shared/data/README.md).
# The -seeds jobs sweep the VO RANSAC seed and the PF seed (3 x 3 runs): whether a result holds up or
# is one lucky sample. Settings were chosen on seeds 0-2: duckietown-heldout-seeds runs seeds no choice saw
# (VO 3-4 x PF 3-5). The vanishing-point camera runs with the capture clock off (monitor.stale_frames,
# on in configs/duckietown.yaml) and the last-step motion guess (backend.odometry_fallback_window 0, 0.3 in
# the config): with the clock on, some of its seed runs are lost (duckietown-vp-clock-seeds).
# duckietown-noclock-seeds: the localisation camera with the vanishing-point camera's two settings (what they cost).
# KITTI has no map: its odometry drift is measured by eval/realdata.py directly (fgloc.odometry.drift).
name: real data
jobs:
- name: duckietown
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-rigid
  config: configs/duckietown.yaml
  eval: {exclude_y_below: 0.0}
  backends: [odometry, kalman, isam2, smooth]
- name: duckietown-seeds
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-rigid
  config: configs/duckietown.yaml
  sweep: {odometry.seed: [0, 1, 2], pf.seed: [0, 1, 2]}
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
- name: duckietown-heldout-seeds
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-rigid
  config: configs/duckietown.yaml
  sweep: {odometry.seed: [3, 4], pf.seed: [3, 4, 5]}
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
- name: duckietown-noclock-seeds
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-rigid
  config: configs/duckietown.yaml
  set: &vp_settings [monitor.stale_frames=false, backend.odometry_fallback_window=0]  # the vanishing-point camera's (*vp_settings)
  sweep: {odometry.seed: [0, 1, 2], pf.seed: [0, 1, 2]}
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
- name: duckietown-vp
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-cal
  config: configs/duckietown.yaml
  set: *vp_settings
  eval: {exclude_y_below: 0.0}
  backends: [odometry, kalman, isam2, smooth]
- name: duckietown-vp-seeds
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-cal
  config: configs/duckietown.yaml
  set: *vp_settings
  sweep: {odometry.seed: [0, 1, 2], pf.seed: [0, 1, 2]}
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
- name: duckietown-vp-clock-seeds
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-cal
  config: configs/duckietown.yaml
  sweep: {odometry.seed: [0, 1, 2], pf.seed: [0, 1, 2]}
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
- name: duckietown-h089
  recording: ${FGLOC_REALDATA_TMP}/duckietown-autobot04-h089
  config: configs/duckietown.yaml
  set: *vp_settings
  eval: {exclude_y_below: 0.0}
  backends: [isam2]
