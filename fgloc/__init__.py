"""fgloc: camera-only localisation on a known track.

Stages (one module each): ``camera``/``bev`` (bird's-eye view), ``lanes`` (paint masks), ``odometry``
(visual odometry), ``pf`` (particle-filter front end), ``backend`` (Kalman / GTSAM), ``localizer``
(the pipeline object), ``mapping`` (map building), ``metrics`` (evaluation). File formats live in
``fgloc.formats``; ``SPEC.md`` of the project fixes them.
"""
__version__ = "0.1.0"
