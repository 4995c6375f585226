# fgloc pipeline config for the KITTI odometry 01 clip (tools/convert_kitti.py writes the SPEC recording):
#   python tools/convert_kitti.py ../shared/data/kitti-odometry-01-clip --out /tmp/kitti01
#   fgloc odometry /tmp/kitti01 --config configs/kitti.yaml --out /tmp/kitti01-vo
# Camera 1.65 m above the road, pitch 0.8 deg: the lowest image row meets the road about 6 m ahead; past
# ~30 m one image row spans more than 0.6 m of road. The car drives 1.3-2.2 m per frame (10 Hz).
bev:
  x_min: 6.0
  x_max: 30.0
  y_max: 10.0
  resolution: 0.06
lanes:
  preset: gray
odometry:
  frontend: orb             # drift over the clip: orb 4.1 % (fgloc odometry, 5-20 m segments), 3.5 % (10-40 m, eval/realdata.py); lk about twice that, with failed steps
  max_translation: 4.0      # at most ~30 m/s at 10 Hz
  keyframe_distance: 0.0    # frame to frame: the view moves 2 m of a 24 m deep BEV per frame
  min_spread_px: 10.0
