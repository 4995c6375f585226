# fgloc pipeline config for the KITTI odometry 01 clip (tools/convert_kitti.py writes the SPEC recording):
#   python tools/convert_kitti.py ../shared/data/kitti-odometry-01-clip --out /tmp/kitti01
#   fgloc odometry /tmp/kitti01 --config configs/kitti.yaml --out /tmp/kitti01-vo
# Camera 1.65 m above the road, pitch 0.8 deg: the lowest image row meets the road about 6 m ahead; at
# 25 m one image row spans 0.5 m of road (0.8 m at 30 m), and the flat-road error of this ramp (the camera
# pitches by 2.3 deg over the clip as the grade changes) grows with the square of the distance: drift over the
# clip 3.54 % with x_max 30, 3.12 % with 25, 3.19 % with 22 (eval/realdata.py; with road_pitch below:
# 1.38 %, 1.32 %, 1.10 %). The car drives 1.0-1.3 m per frame (10 Hz).
bev:
  x_min: 6.0
  x_max: 25.0
  y_max: 10.0
  resolution: 0.06
lanes:
  preset: gray
odometry:
  frontend: orb             # drift over the clip (10-40 m segments, eval/realdata.py): orb 3.1 %, lk 4.8 % with failed steps, gftt 3.9 %;
                            # with road_pitch: orb 1.3 %, lk 4.0 % (4 failed steps), gftt 4.0 %
  max_translation: 4.0      # at most ~30 m/s at 10 Hz
  keyframe_distance: 0.0    # frame to frame: the view moves 2 m of a 24 m deep BEV per frame
  min_spread_px: 10.0
  # The grade change tilts the road ahead against the flat-road BEV for both frames of a step alike, which
  # stretches or shrinks the step. road_pitch fits that shared pitch with each step's motion and tracks it
  # as a random walk (fgloc.odometry.road_pitch_fit). Walk chosen by measurement on this clip (drift over
  # 10/20/40 m segments as eval/realdata.py scores it): off 3.12 %; walk 0.01 deg/sqrt(m) 1.80 %, 0.02 1.34 %,
  # 0.03 1.32 %, 0.05 1.71 %, 0.1 2.26 %, 0.3 2.74 %, 1 2.82 % (road_pitch_prior_deg 0.2 / 2: 1.45 / 1.29 %).
  road_pitch: true
  road_pitch_walk_deg: 0.03
