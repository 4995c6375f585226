"""Map building from recorded laps with SLAM loop closure (``fgloc build-map``)."""
from .accumulate import LaneAccumulator, MapGrid, PackedMasks, accumulate, observed_region
from .build import ANCHORS, MapBuild, Track, build_map, track_recording, write_build
from .compare import chamfer_summary, odometry_error_growth, paint_distances

__all__ = ["ANCHORS", "LaneAccumulator", "MapBuild", "MapGrid", "PackedMasks", "Track", "accumulate", "build_map",
           "chamfer_summary", "observed_region", "odometry_error_growth", "paint_distances", "track_recording", "write_build"]
