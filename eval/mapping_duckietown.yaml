# fgloc build-map on the real Duckietown run (1/10 scale robot, 0.585 m tiles):
#   python -m fgloc build-map ../shared/data/duckietown-autobot04 --out /tmp/duck-map \
#       --config eval/mapping_duckietown.yaml --camera configs/cameras/duckietown-autobot04.yaml
# Every length of the mapping section is the kart default scaled to the robot (about 1/10).
bev: {x_min: 0.12, x_max: 0.6, y_max: 0.30, resolution: 0.002}  # as configs/duckietown.yaml: the VO needs it (x_min 0.1, y_max 0.25: 1.09 m median error vs GT, 0.30 here)
lanes: {preset: duckietown}
odometry:                          # as configs/duckietown.yaml (without it the default pitch monitor
  frontend: orb                    # "corrected" the pitch by 12 deg and the VO ran 1.5 m off)
  max_translation: 0.15
  keyframe_distance: 0.1
  keyframe_angle: 0.2
  restart_after_gap: false
  pitch_monitor: false
mapping:
  resolution: 0.005
  frame_step: 2
  margin_m: 0.2
  valid_erode_px: 4
  max_range_m: 0.3                 # map only the near BEV (0.1-0.3 m): on GT poses median 3.0 -> 2.0 cm
  odometry_sigma_xy_per_m: 0.1     # this VO drifts about 10 % (metric scale about 12 % large)
  odometry_sigma_yaw_per_m: 0.05
  odometry_sigma_floor: [0.0005, 0.002]
  odometry_bridge_sigma: [0.1, 1.0]  # the VO fails on 117 frames (plain floor, blurred turns) and bridges them at constant
                                   # velocity (the first turn, 1.5-3.0 s: +0.84 rad where the GT turns +0.52); told so, the graph puts the closure's
                                   # correction there (closure GNC weight 0.44 -> 1.0; paint median 4.7 -> 2.9 cm; 2.9-3.0 for
                                   # 0.05-0.2 m/s and 0.5-2 rad/s; VO seeds 1 / 2: 2.2 -> 2.7, 2.5 -> 2.5 cm)
  keyframe_spacing_m: 0.25
  end_keyframes: true              # the run stops 0.4-0.5 m short of its start: its two ends meet only end to end,
  continuation_radius_m: 0.4       # closed where the end's lines continue the start's (0.25-0.5 m: trajectory
                                   # error median 29.7 -> 20.6-22.9 cm; no ICP closure: the ends share ~9 cm of paint)
  submap_length_m: 1.6
  submap_resolution: 0.005
  min_separation_m: 4.0
  gate_radius_m: 1.5
  coarse_resolution: 0.01
  peak_exclusion_m: 0.1
  search_yaw_deg: 20.0
  icp_max_distance: 0.025
  max_rmse: 0.012
  max_correction_m: 1.0
  closure_sigma: [0.005, 0.01]
  start_sigma: [0.001, 0.001, 0.002]
