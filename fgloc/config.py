"""Pipeline configuration: one pydantic model per stage inside :class:`PipelineConfig`.

Loaded from YAML (``configs/default.yaml`` holds every tunable with its documentation), overridden on
the command line with ``--set section.key=value`` and written beside every result. A misspelt key is
an error, never ignored. Defaults live here, documented where they are declared.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, Optional

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .formats import FormatError, load_yaml


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class BevConfig(Section):
    """The bird's-eye-view region in the vehicle frame and its raster."""

    x_min: float = Field(1.5, description="nearest ground distance ahead of the reference point, m")
    x_max: float = Field(7.5, description="farthest ground distance ahead, m")
    y_max: float = Field(3.0, description="half width of the region (left and right of the axis), m")
    resolution: float = Field(0.02, gt=0, description="BEV metres per pixel")


class LaneConfig(Section):
    """Lane-paint mask: ROI, Gaussian blur, HSV thresholds (exposure-adaptive), morphological clean-up."""

    preset: Literal["white", "duckietown", "gray", "custom"] = Field(
        "white", description="threshold preset: white paint on asphalt, Duckietown white/yellow/red tape, "
        "brightness only (grayscale cameras), or custom (hsv_ranges)")
    hsv_ranges: Optional[dict[str, list[list[int]]]] = Field(
        None, description="per colour name a list of [h_lo, h_hi, s_lo, s_hi, v_lo, v_hi] (OpenCV HSV: h 0-179, "
        "s and v 0-255), inclusive; replaces the preset's table; required for preset custom")
    colours: Optional[list[str]] = Field(None, description="colours that make the mask (default: all of the table)")
    blur_sigma_px: float = Field(1.0, ge=0, description="Gaussian blur before thresholding, BEV px (0 = off)")
    adaptive: bool = Field(True, description="scale the v thresholds by the frame's road brightness (exposure)")
    reference_road_v: Optional[float] = Field(
        None, gt=0, description="road brightness (v, 0-255) the v thresholds are tuned for (default: the preset's)")
    adaptive_percentile: float = Field(50.0, gt=0, lt=100, description="percentile of v over the ROI taken as "
                                       "the road brightness (paint must cover less than the rest)")
    adaptive_gain: tuple[float, float] = Field((0.4, 1.6), description="clamp of the threshold scale factor")
    adaptive_noise_k: float = Field(4.0, ge=0, description="keep the v threshold this many road-noise standard "
                                    "deviations (from the inter-quartile range) above the road (0 = off)")
    shading_window_px: int = Field(
        0, ge=0, description="divide out the illumination (shadows) before thresholding: brightness relative to "
        "the local bare road (grey opening) over a window of this size, BEV px; wider than the widest paint "
        "and its gaps (zebra stripes), e.g. 60 = 1.2 m at 2 cm/px (configs/sim-kart.yaml); 0 = off (on the "
        "real RDW stills it cost precision: not yet tuned on real shadows)")
    roi: tuple[float, float, float, float] = Field(
        (0.0, 1.0, 0.0, 1.0), description="BEV region used, fractions of the raster: top, bottom, left, right")
    valid_erode_px: int = Field(2, ge=0, description="shrink the camera's valid BEV region by this, px")
    open_px: int = Field(0, ge=0, description="morphological opening kernel (removes specks), px (0 = off)")
    close_px: int = Field(0, ge=0, description="morphological closing kernel (fills gaps), px (0 = off)")


class OdometryConfig(Section):
    """Visual odometry on the BEV: features, keyframes, robust rigid fit with camera tilt, step covariance."""

    frontend: Literal["orb", "gftt", "fast", "lk"] = Field(
        "lk", description="feature front end: orb (ORB + BF Hamming), gftt / fast (corners + ORB descriptors + "
        "BF Hamming), lk (GFTT corners tracked by pyramidal Lucas-Kanade); star needs opencv-contrib (absent)")
    blur_sigma: float = Field(1.0, ge=0, description="Gaussian blur before detection (common scale), BEV px")
    max_features: int = Field(300, gt=0, description="keypoints per frame at most")
    fast_threshold: int = Field(12, gt=0, description="FAST threshold (orb and fast front ends), grey levels")
    gftt_quality: float = Field(0.005, gt=0, description="GFTT quality level relative to the best corner")
    min_distance_px: float = Field(7.0, gt=0, description="GFTT minimum distance between corners, BEV px")
    patch_size: int = Field(21, ge=7, description="ORB descriptor patch size, BEV px")
    orb_levels: int = Field(3, ge=1, description="ORB pyramid levels (the BEV is metric: scale hardly changes)")
    match: Literal["crosscheck", "ratio"] = Field("crosscheck", description="BF matching: cross-check or ratio test")
    ratio: float = Field(0.8, gt=0, le=1, description="Lowe ratio for match=ratio")
    lk_window: int = Field(11, ge=5, description="Lucas-Kanade window, BEV px")
    lk_levels: int = Field(2, ge=0, description="Lucas-Kanade pyramid levels above the base")
    valid_erode_px: int = Field(8, ge=0, description="keypoints kept this far inside the BEV's valid region, px")
    ransac_iterations: int = Field(64, gt=0, description="2-point rigid hypotheses per step")
    ransac_threshold_px: float = Field(1.5, gt=0, description="inlier distance for the rigid fit, BEV px")
    min_inliers: int = Field(15, ge=3, description="fewer inliers = failed step")
    min_inlier_ratio: float = Field(0.05, ge=0, le=1, description="lower inlier fraction of matches = failed step")
    min_spread_px: float = Field(10.0, ge=0, description="smaller RMS spread of inliers = degenerate, failed step")
    estimate_tilt: bool = Field(True, description="fit each frame's camera pitch/roll vibration with the motion "
                                "(needs the camera's extrinsics)")
    tilt_prior_deg: float = Field(0.5, gt=0, description="prior std of that tilt, deg")
    restart_after_gap: bool = Field(
        True, description="start a new VO chain at the first usable frame after a gap of at least pf.gap_min_s "
        "(dropped frames, a blind spell: VO cannot bridge that far); false where a gap is only a timestamp stall "
        "of consecutive images (configs/duckietown.yaml)")
    pitch_monitor: bool = Field(
        True, description="estimate the keyframe camera's own pitch error each step and, when its median over "
        "pitch_monitor_window steps passes pitch_monitor_deg, rebuild the BEV with the corrected pitch (a bump "
        "re-mounted the camera); needs estimate_tilt. Off where the BEV motion is not rigid for the camera "
        "(configs/duckietown.yaml: the estimate sits 6 deg off there and the correction loses the run)")
    pitch_monitor_deg: float = Field(1.0, gt=0, description="pitch monitor: median pitch error that triggers, deg")
    pitch_monitor_window: int = Field(20, ge=2, description="pitch monitor: VO steps in the median")
    pitch_monitor_z: float = Field(
        4.0, ge=0, description="pitch monitor: the median must also pass this many robust standard deviations of "
        "the window medians seen without a jump (vibration on a rough road swings it past pitch_monitor_deg; "
        "the first pitch_monitor_window medians are only learnt); 0 = pitch_monitor_deg alone")
    pitch_monitor_persist_s: float = Field(
        0.2, ge=0, description="pitch monitor: and stay past both for this long, s (0 = trigger at once)")
    road_pitch: bool = Field(
        False, description="fit, with each step's motion, the pitch of the road ahead against the camera that both "
        "frames share (a changing grade under the flat-road BEV stretches the step) and track it from step to step "
        "(configs/kitti.yaml); needs estimate_tilt")
    road_pitch_prior_deg: float = Field(0.5, gt=0, description="road pitch: prior std at the start of a chain, deg")
    road_pitch_walk_deg: float = Field(0.03, gt=0, description="road pitch: random walk of the grade, deg per "
                                       "square root of a metre driven")
    residual_floor_px: float = Field(0.3, ge=0, description="floor on the residual std used for the covariance, px")
    rel_sigma_long: float = Field(0.04, ge=0, description="extra longitudinal std per metre of the step (motion blur, "
                                  "heave, pitch-vs-translation ambiguity)")
    rel_sigma_lat: float = Field(0.01, ge=0, description="extra lateral std per metre of the step")
    cov_scale: float = Field(2.5, gt=0, description="factor on the fit's standard deviations (residual model errors); "
                             "with the two above calibrated on a simulated realistic lap (per-step NEES)")
    max_translation: float = Field(1.5, gt=0, description="a step moving farther is failed (no jumps), m")
    min_motion: float = Field(0.0, ge=0, description="drop frames moving less than this (0 = off), m; the next "
                              "step then spans the gap from the last kept frame")
    min_rotation: float = Field(0.002, ge=0, description="with min_motion: also turning less than this, rad")
    keyframe_distance: float = Field(1.0, ge=0, description="a new keyframe once the vehicle is this far from the "
                                     "last one, m (0 = every frame is a keyframe: frame-to-frame VO)")
    keyframe_angle: float = Field(0.2, ge=0, description="a new keyframe once the vehicle turned this much from it, rad")
    keyframe_min_fraction: float = Field(0.5, ge=0, le=1, description="a new keyframe once fewer than this fraction "
                                         "of its keypoints are still inliers")
    max_bridge: int = Field(3, ge=0, description="failed frames bridged from the last good frame before the chain "
                            "restarts at the current frame")
    wheel_fusion: bool = Field(False, description="fuse the recording's odometry.csv (v, omega) by inverse covariance")
    wheel_sigma_v: float = Field(0.3, gt=0, description="wheel speed noise (white, per sample interval), m/s")
    wheel_sigma_omega: float = Field(0.05, gt=0, description="yaw-rate noise (white, per sample interval), rad/s")
    seed: int = Field(0, description="RANSAC random seed")


class PaintClass(Section):
    """One paint class of ``pf.paint_classes``: lane-mask colours (LaneDetector preset names) and map labels."""

    colours: list[str] = Field(..., min_length=1, description="lane-mask colours of this class, e.g. [white, red]")
    labels: list[int] = Field(..., min_length=1, description="map label values of this class, e.g. [1, 3]")
    max_ahead_m: float | None = Field(
        None, gt=0, description="score this class's map paint only where it lies at most this far ahead of the "
        "vehicle (BEV x, m), e.g. a colour the camera shifts with distance (Duckietown's red tape turns orange "
        "far ahead); null: the whole view")


class ParticleConfig(Section):
    """Particle-filter measurement front end: map views, chamfer or HOG similarity, MCL with recovery."""

    n_particles: int = Field(200, gt=0, description="particles while tracking")
    seed: int = Field(0, description="particle filter random seed (the Localizer's unless it is given one)")
    n_init: int = Field(2000, gt=0, description="dense cloud at start, after a gap and on recovery; the best are kept")
    converged_spread_m: float = Field(
        0.5, gt=0, description="cut the dense cloud to n_particles once its weighted xy spread is below, m")
    dense_max_updates: int = Field(60, ge=1, description="cut the dense cloud after this many updates anyway")
    fuse_max_spread_m: float | None = Field(
        0.5, gt=0, description="the Localizer fuses the cloud only once it is settled: not dense (start, gap, recovery) "
        "and with a weighted xy spread below this, m (a wide cloud's mean can sit between look-alike places: after 5 "
        "unreadable frames one pulled the graph 0.07 rad off); null: fuse every cloud")
    view_shape: tuple[int, int] = Field(
        (32, 64), description="rows (forward), cols (lateral) of the map views and the observation they are compared "
        "with (19 x 9 cm pixels; 64x128 measured as accurate and 5x slower)")
    hog_cell: int = Field(4, ge=2, description="HOG cell size, view pixels (4 at 32x64 = the paper's 16x8 cells)")
    hog_block: int = Field(2, ge=1, description="HOG block size, cells")
    hog_bins: int = Field(9, ge=2, description="HOG unsigned orientation bins")
    similarity: Literal["hog-l2", "hog-chi2", "chamfer"] = Field(
        "chamfer", description="view-vs-mask distance (chamfer: measured more accurate and faster than HOG)")
    temperature: float = Field(0.02, gt=0, description="likelihood exp(-d / temperature), d in [0, 1]")
    blur_m: float = Field(0.05, ge=0, description="Gaussian blur of map and mask before comparing, m")
    chamfer_truncate_m: float = Field(0.5, gt=0, description="chamfer: distance at which a miss stops costing more, m")
    observed_weight: float = Field(
        0.3, ge=0, description="weight of an observed-paint term added to the distance: the mean truncated "
        "(chamfer_truncate_m) distance from observed paint to the nearest map paint of any class (a likelihood "
        "field), which charges poses whose view leaves seen paint unexplained; 0 = off (0.3 lowered the "
        "simulated kart's longitudinal and max errors, eval/suites/sim-observed-paint.yaml; on Duckietown's "
        "cluttered masks it did not pay, configs/duckietown.yaml turns it off: README; measured with the chamfer "
        "similarity only)")
    observed_points: int = Field(500, ge=10, description="observed-paint term: at most this many paint pixels, "
                                 "evenly spread over the mask")
    paint_classes: list[PaintClass] | None = Field(
        None, description="chamfer by paint class: each class's map paint (map labels) is matched only to the "
        "observed paint of its lane colours, e.g. white and yellow apart, which tells a lane from its mirror image "
        "(the oncoming lane); each class {colours, labels, optionally max_ahead_m}; needs a map with paint labels "
        "(map.yaml 'labels' or labels.png); null: one class")
    min_paint_fraction: float = Field(
        0.005, ge=0, description="skip the update when less than this fraction of seen BEV pixels is paint")
    motion_noise_scale: float = Field(1.5, ge=0, description="predict noise = this x the VO step's std")
    motion_noise_min: tuple[float, float, float] = Field(
        (0.03, 0.015, 0.005), description="per-step noise floor (forward m, left m, yaw rad)")
    failed_step_sigma: tuple[float, float, float] = Field(
        (0.15, 0.05, 0.03), description="per-step noise when the VO step failed (forward m, left m, yaw rad)")
    resample_fraction: float = Field(0.5, gt=0, le=1, description="resample when n_eff < this x particles")
    multimodal_separation_m: float = Field(1.0, gt=0, description="two clusters this far apart are two modes, m")
    multimodal_min_weight: float = Field(0.15, gt=0, lt=0.5, description="weight each of two modes must hold")
    recovery: bool = Field(True, description="spread a challenger cloud along the routes when the match stays bad")
    recovery_ratio: float = Field(
        0.7, gt=0, lt=1, description="an update is bad when its best score (1 - distance) is below this x the "
        "running mean of good updates' best scores")
    recovery_patience: int = Field(15, ge=1, description="consecutive bad updates before recovery")
    recovery_sigma: tuple[float, float] = Field(
        (0.3, 0.1), description="challenger particles around the route: lateral m, yaw rad")
    recovery_confirm: int = Field(
        10, ge=1, description="recovery: the challenger cloud replaces the tracked one after matching better for "
        "this many consecutive updates while the tracked one matches badly (dropped after as many good ones)")
    recovery_ahead_m: float = Field(
        40.0, ge=0, description="recovery: part of the challenger cloud within this far ahead of the estimate, m (0: none)")
    recovery_back_m: float = Field(5.0, ge=0, description="recovery: ... and this far behind it, m")
    recovery_ahead_fraction: float = Field(
        0.5, ge=0, le=1, description="recovery: share of the challenger cloud placed near the estimate")
    recenter_fraction: float = Field(0.2, ge=0, le=1, description="share of particles redrawn from the back end's marginal")
    gap_min_s: float = Field(
        0.25, gt=0, description="a failed step this long after the previous one (frames dropped) is a gap: the "
        "cloud moves along the routes at the running speed and is re-drawn dense, s")
    gap_speed_sigma: float = Field(0.1, ge=0, description="gap: std of the distance travelled, share of it")
    route: Optional[str] = Field(
        None, description="the map route the vehicle drives (its planned route), if known: gaps are bridged and "
        "recoveries spread along it alone, and the back ends take a bridged gap's motion as their guess (it "
        "follows the road's curve and the junction's branch); null = every route")
    gap_sigma: tuple[float, float, float] = Field(
        (0.5, 0.2, 0.05), description="gap: added std along the route m, across it m, of heading rad")


class KalmanConfig(Section):
    """The paper's Kalman fusion back end (state x, y, v, yaw, yaw rate)."""

    accel_sigma: float = Field(2.0, gt=0, description="process noise: forward acceleration std, m/s^2")
    yaw_accel_sigma: float = Field(2.0, gt=0, description="process noise: yaw acceleration std, rad/s^2")
    pose_sigma: tuple[float, float, float] = Field(
        (0.02, 0.02, 0.01), description="process noise on the pose per second (x m, y m, yaw rad)")
    init_speed_sigma: float = Field(3.0, gt=0, description="prior std of the speed, m/s")
    init_yaw_rate_sigma: float = Field(1.0, gt=0, description="prior std of the yaw rate, rad/s")
    gate_chi2: Optional[float] = Field(
        16.27, gt=0, description="innovation gate on PF pose measurements (chi2, 3 dof; 16.27 = 99.9 %); null = none "
                                 "(the paper's filter)")
    gate_reset_after: int = Field(30, ge=1, description="after this many gated measurements in a row, accept again "
                                                        "(the filter, not the PF, is taken to be lost)")


class BackendConfig(Section):
    """Fusion back end: factor graph (iSAM2 online, Levenberg-Marquardt offline) or a baseline."""

    kind: Literal["isam2", "kalman", "odometry"] = Field("isam2", description="fusion back end")
    online_solver: Literal["fixed_lag", "isam2_window", "isam2_full"] = Field(
        "fixed_lag", description="online solver: gtsam IncrementalFixedLagSmoother, plain ISAM2 re-anchored "
                                 "every window, or plain ISAM2 over the whole run (unbounded)")
    window: float = Field(1.0, gt=0, description="smoothing window length, in window_unit")
    window_unit: Literal["s", "keys"] = Field("s", description="unit of window: seconds or keyframes")
    keyframes: Literal["every", "motion"] = Field(
        "every", description="one graph key per processed frame, or a key when the motion since the last key "
                             "exceeds keyframe_distance / keyframe_yaw / keyframe_max_dt")
    keyframe_distance: float = Field(0.3, gt=0, description="'motion' policy: travel that makes a new key, m")
    keyframe_yaw: float = Field(0.05, gt=0, description="'motion' policy: turn that makes a new key, rad")
    keyframe_max_dt: float = Field(0.2, gt=0, description="'motion' policy: longest time between keys, s")
    robust_kernel: Literal["cauchy", "huber", "none"] = Field(
        "cauchy", description="m-estimator on the particle-filter pose factors")
    robust_param: float = Field(4.0, gt=0, description="kernel width on the whitened (Mahalanobis) error, sigmas")
    measurement_cov_scale: float = Field(
        4.0, ge=1, description="variance inflation of particle-filter pose factors, against double counting "
                               "the odometry and earlier masks already inside the particle cloud (not applied "
                               "to factors decorrelated with the cloud before the update)")
    decorrelate_max_sigma_ratio: float = Field(
        10.0, gt=1, description="decorrelated pose factors (prior cloud given): largest sigma, as a multiple of "
                                "the posterior's, in directions the mask did not inform")
    decorrelate_max_shift: float | None = Field(
        10.0, gt=0, description="decorrelated pose factors whose mean lies more than this many posterior sigmas from "
                                "the cloud's own mean are skipped: the two cloud means' Monte Carlo noise, amplified "
                                "where this mask added little, not a measurement; null: keep them all")
    measurement_floor_xy: float = Field(0.02, gt=0, description="smallest sigma of a pose factor, x and y, m")
    measurement_floor_yaw: float = Field(0.005, gt=0, description="smallest sigma of a pose factor, yaw, rad")
    map_sigma_xy: float = Field(
        0.03, ge=0, description="accuracy of the map itself (a drawn or built map: a few cm; 0 for a map exact by "
        "construction), x and y, m: added to every reported covariance, whatever the back end, because a map "
        "error is shared by all frames nearby and does not average out")
    map_sigma_yaw: float = Field(0.003, ge=0, description="accuracy of the map's line directions, rad (see map_sigma_xy)")
    odometry_floor_xy: float = Field(0.002, gt=0, description="smallest sigma of one odometry step, x and y, m")
    odometry_floor_yaw: float = Field(0.001, gt=0, description="smallest sigma of one odometry step, yaw, rad")
    nonholonomic_sigma: float | None = Field(
        0.01, gt=0, description="replace each VO step's sideways motion by the arc's (no side slip), with this "
                                "sigma per metre travelled; null = use the VO's own sideways motion")
    odometry_fallback_xy: float = Field(
        0.1, gt=0, description="sigma of a failed odometry step (constant-velocity guess), x and y, m")
    odometry_fallback_yaw: float = Field(0.05, gt=0, description="sigma of a failed odometry step, yaw, rad")
    odometry_fallback_curvature: float = Field(
        0.0, ge=0, description="a constant-velocity guess may miss a turn begun or ended in it: std of the path's "
        "curvature, 1/m; the guess of distance d then has heading std += this x d and sideways std += this x d^2 / 2 "
        "(0 = off: only the sigmas relative to the guessed motion)")
    odometry_fallback_window: float = Field(
        0.0, ge=0, description="the constant-velocity guess's velocity: mean of the good VO steps of the last this many "
        "seconds (0 = the last good step alone, whose yaw noise a long gap multiplies)")
    gate_chi2: float | None = Field(
        16.27, gt=0, description="Mahalanobis gate on pose factors against the prediction (chi2, 3 dof; "
                                 "16.27 = 99.9 %); null = no gate")
    gate_reset_after: int = Field(
        30, ge=1, description="after this many gated pose factors in a row that agree with each other, accept "
                              "them without the robust kernel until one passes the gate (the graph is lost)")
    gate_reset_max_sigmas: float | None = Field(
        30.0, gt=0, description="... unless they lie further than this many sigmas from the graph's prediction "
        "(Mahalanobis distance, as the gate's): then the PF is taken to be lost and is pulled back to the "
        "graph; null = no limit")
    relinearize_threshold: float = Field(0.01, gt=0, description="iSAM2 relinearisation threshold (tangent units)")
    relinearize_skip: int = Field(1, ge=1, description="iSAM2: check relinearisation every this many updates")
    batch_max_iterations: int = Field(100, ge=1, description="offline Levenberg-Marquardt iteration limit")


class MappingConfig(Section):
    """Map building from recorded laps: probabilistic lane grid, keyframe submaps, loop closure, pose graph."""

    resolution: float = Field(0.02, gt=0, description="built map metres per pixel")
    frame_step: int = Field(2, ge=1, description="use every this many frames (masks and graph nodes)")
    margin_m: float = Field(2.0, ge=0, description="extra map border around everything seen, m")
    valid_erode_px: int = Field(4, ge=0, description="shrink the BEV's valid region before it counts as observed, px")
    max_range_m: float | None = Field(None, gt=0, description="accumulate only BEV ground this far ahead at most, m "
                                      "(the near BEV is the sharpest and least sensitive to calibration; null = all)")
    min_observations: float = Field(3.0, gt=0, description="a map pixel seen fewer times stays unknown (0)")
    paint_threshold: float = Field(0.4, gt=0, lt=1, description="lanes.png = 255 where P(paint) >= this")
    odometry_sigma_xy_per_m: float = Field(0.02, gt=0, description="pose-graph odometry std per metre travelled, m/m")
    odometry_sigma_yaw_per_m: float = Field(0.004, gt=0, description="pose-graph odometry yaw std per metre, rad/m")
    odometry_bridge_sigma: tuple[float, float] = Field(
        (0.5, 0.5), description="pose-graph odometry std added per second of a step the VO could not measure and "
        "bridged at constant velocity (m/s, rad/s: how far speed and yaw rate may change meanwhile); so a closure's "
        "correction goes where the odometry guessed (0 = a guess counts as measured)")
    odometry_sigma_floor: tuple[float, float] = Field(
        (0.005, 0.002), description="pose-graph odometry std floor per node step (m, rad)")
    keyframe_spacing_m: float = Field(4.0, gt=0, description="a keyframe submap every this many metres travelled")
    end_keyframes: bool = Field(False, description="also a keyframe at each recording's first and last node, its "
                                "submap one-sided (a run that nearly closes its loop meets its start only there)")
    submap_length_m: float = Field(24.0, gt=0, description="path length whose masks make one submap, m")
    submap_resolution: float = Field(0.05, gt=0, description="submap raster for matching, m/px")
    descriptor_bins: int = Field(24, ge=4, description="rings of the rotation-invariant submap descriptor")
    descriptor_max_distance: float = Field(0.35, gt=0, description="candidates need a descriptor distance below this")
    min_separation_m: float = Field(40.0, gt=0, description="same-recording candidates this far apart along the path, m")
    gate_radius_m: float = Field(15.0, gt=0, description="spatial gate on the drifting poses, m")
    gate_yaw_deg: float = Field(40.0, gt=0, description="heading gate on the drifting poses, deg")
    max_candidates_per_keyframe: int = Field(1, ge=1, description="best candidates kept per keyframe")
    search_yaw_deg: float = Field(12.0, ge=0, description="coarse search half range around the odometry heading, deg")
    search_yaw_step_deg: float = Field(1.0, gt=0, description="coarse search heading step, deg")
    coarse_resolution: float = Field(0.1, gt=0, description="coarse search raster, m/px")
    peak_exclusion_m: float = Field(1.5, gt=0, description="rival peaks of the coarse search lie this far from the best, m")
    icp_method: Literal["point-to-point", "point-to-plane", "kiss-icp"] = Field(
        "point-to-plane", description="registration that verifies a candidate")
    icp_max_distance: float = Field(0.25, gt=0, description="final ICP correspondence distance, m")
    refine_radius_m: float = Field(0.0, ge=0, description="refine the registration on paint this close to the "
                                   "keyframes, m (0 = off; 8 measured worse on the 10 fps bench)")
    min_fitness: float = Field(0.6, gt=0, le=1, description="accept: fraction of points with a correspondence")
    max_rmse: float = Field(0.06, gt=0, description="accept: inlier RMSE, m")
    min_peak_ratio: float = Field(1.15, ge=1, description="accept: best coarse score over the best far-off one "
                                  "(a unique match, not a slide along a straight)")
    slide_closures: bool = Field(False, description="accept a match that is ambiguous only along parallel paint "
                                 "(a straight: the lines pin it across and in heading, not along) as a closure that "
                                 "holds across the paint and in heading only")
    slide_max_ratio: float = Field(0.05, ge=0, le=1, description="slide closures: the matched paint counts as "
                                   "parallel lines when its normals' scatter has eigenvalue ratio below this")
    continuation_radius_m: float = Field(0.0, ge=0, description="end keyframes whose submaps only meet end to end "
                                         "(a run that stops short of its start: no shared paint to register) are "
                                         "closed as a slide closure where, within this radius of the earlier "
                                         "keyframe, the later one's paint lines continue the earlier one's (0 = off)")
    slide_along_sigma_m: float = Field(10.0, gt=0, description="slide closures: std along the paint, m (loose: no "
                                       "information there)")
    max_correction_m: float = Field(6.0, gt=0, description="accept: correction of the odometry relative pose at most, m")
    max_correction_fraction: float = Field(0.05, ge=0, description="... plus this fraction of the path between")
    closure_sigma: tuple[float, float] = Field((0.05, 0.01), description="closure factor std (m, rad)")
    closure_sigma_across: float | None = Field(
        None, gt=0, description="closure std across the matched paint, m (null = closure_sigma[0] every way); "
        "closure_sigma[0] then holds along it, where a registration slides")
    closure_sigma_across_points: float | None = Field(
        None, gt=0, description="closure_sigma_across for the solve with hand-marked points (--anchor-points; null "
        "= closure_sigma_across): there the points hold the map's shape, and the closures' place-bound across "
        "errors, which tightly weighted bend a map held only at its start, just align the laps")
    robust_kernel: Literal["gnc", "cauchy", "huber"] = Field(
        "gnc", description="closure outliers: graduated non-convexity (Geman-McClure), or LM with a fixed kernel")
    robust_param: float = Field(2.0, gt=0, description="cauchy / huber: kernel width on the whitened closure error, sigmas")
    start_sigma: tuple[float, float, float] = Field(
        (0.01, 0.01, 0.005), description="start prior std where the recording gives none / anchor none (m, m, rad)")
    anchor_point_sigma_m: float = Field(
        0.02, gt=0, description="std of a hand-marked anchor point (build-map --anchor-points), m")


class OutputConfig(Section):
    """Results folders and logging."""

    results_dir: str = Field("results", description="parent folder of timestamped results folders")


class MonitorConfig(Section):
    """Per-frame fault checks (fgloc.faults.FrameMonitor) in the Localizer, and the capture clock
    (fgloc.stamps.CaptureClock) in the Localizer and in dead reckoning."""

    detect_occluders: bool = Field(
        True, description="treat a large textureless region of the road ahead as an occluder (kept out of VO, "
        "no PF update that frame); false where the floor itself is plain (configs/duckietown.yaml: 79 of 816 "
        "real frames were flagged)")
    no_paint_s: float = Field(
        3.0, gt=0, description="log when no lane paint has been seen for this long (the PF coasts on odometry) "
        "and again when paint is back; the simulated lap has natural stretches of 2 s)")
    gated_run: int = Field(
        5, ge=1, description="this many PF poses in a row refused by the back end's gate (inconsistent with the "
        "odometry) are logged as a map / lane-mask disagreement (single refusals happen on clean laps)")
    stale_frames: bool = Field(
        False, description="re-time stale frames (fgloc.stamps.CaptureClock): after a stall in the stamps, frames "
        "whose image changed no more than usual were taken before it and get the previous time + one frame "
        "interval, until the image jumps (the Duckietown run: 3 frames after each of its 2 stalls). On in "
        "configs/duckietown.yaml with the camera of fitted intrinsics; with the vanishing-point-only camera the re-timed "
        "0.76 / 0.92 s gaps, which VO cannot match across, lose 3 of 9 seed runs (README, real recordings)")
    stall_factor: float = Field(3.0, gt=1, description="a stamp step over this many median frame intervals is a stall")
    stale_change_factor: float = Field(
        2.0, gt=1, description="an image change (mean grey difference of 80x60 thumbnails) over this many times the "
        "median change is motion: ends a stale run, and a stall followed by it was a real capture gap")
    stale_max_frames: int = Field(
        5, ge=1, description="at most this many stale frames after one stall (Duckietown: 3; a jump the change "
        "measure misses re-times at most this many fresh frames)")


class PipelineConfig(Section):
    bev: BevConfig = BevConfig()
    lanes: LaneConfig = LaneConfig()
    odometry: OdometryConfig = OdometryConfig()
    pf: ParticleConfig = ParticleConfig()
    kalman: KalmanConfig = KalmanConfig()
    backend: BackendConfig = BackendConfig()
    mapping: MappingConfig = MappingConfig()
    monitor: MonitorConfig = MonitorConfig()
    output: OutputConfig = OutputConfig()


class ConfigError(FormatError):
    """A configuration file or override that does not fit the config models."""


def _set_dotted(d: dict, dotted: str, value: Any, source: str) -> None:
    keys = dotted.split(".")
    node = d
    for k in keys[:-1]:
        node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise ConfigError(source, f"'{dotted}': '{k}' is not a section")
    node[keys[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``section.key=value`` -> (dotted key, YAML-parsed value)."""
    if "=" not in text:
        raise ConfigError("--set", f"'{text}' is not of the form section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> PipelineConfig:
    """Load a pipeline config (defaults where ``path`` is None) and apply ``--set`` overrides."""
    data: dict = load_yaml(path) if path is not None else {}
    source = str(path) if path is not None else "defaults"
    for ov in overrides:
        key, value = parse_override(ov)
        _set_dotted(data, key, value, "--set")
        source += f" + --set {ov}"
    try:
        return PipelineConfig.model_validate(data)
    except ValidationError as e:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc'])}: "
            + ("unknown key (misspelt?)" if err["type"] == "extra_forbidden" else err["msg"])
            for err in e.errors())
        raise ConfigError(source, problems) from None


def config_to_yaml(cfg: BaseModel, with_docs: bool = True) -> str:
    """YAML text of a config, with each field's description as a comment when ``with_docs``."""
    lines: list[str] = []

    def emit(model: BaseModel, indent: str) -> None:
        for name, finfo in type(model).model_fields.items():
            value = getattr(model, name)
            if isinstance(value, BaseModel):
                doc = (type(value).__doc__ or "").strip().splitlines()
                if with_docs and doc:
                    lines.append(f"{indent}# {doc[0]}")
                lines.append(f"{indent}{name}:")
                emit(value, indent + "  ")
            else:
                if isinstance(value, list) and value and isinstance(value[0], BaseModel):  # e.g. pf.paint_classes
                    value = [v.model_dump() for v in value]
                dumped = yaml.safe_dump({name: value}, default_flow_style=True, width=1000).strip()
                dumped = dumped[1:-1] if dumped.startswith("{") else dumped
                note = f"  # {finfo.description}" if with_docs and finfo.description else ""
                lines.append(f"{indent}{dumped}{note}")

    emit(cfg, "")
    return "\n".join(lines) + "\n"


def save_config(cfg: BaseModel, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(config_to_yaml(cfg), encoding="utf-8")
    return path
