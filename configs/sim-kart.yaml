# fgloc pipeline config for the simulated kart (fgloc simulate, maps/rdw-practice, default BEV at 2 cm/px).
#   fgloc localize REC --config configs/sim-kart.yaml --out DIR
# Everything else is the default (configs/default.yaml).
lanes:
  # Divide out the simulator's shadows before thresholding (1.2 m window): on a whole realistic lap the
  # mask's 5th-percentile recall goes 0.70 -> 0.80 against the true map (python eval/lane_quality.py REC), and
  # without it the seed-9 lap of eval/suites/sim-10seeds.yaml loses the outer line in a shadow and the PF +
  # Kalman jumps to a look-alike 55 m away. Off by default: on the real RDW stills it cost precision.
  shading_window_px: 60
