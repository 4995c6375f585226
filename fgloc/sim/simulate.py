"""``simulate()``: drive a route of a map and write a SPEC recording folder with exact ground truth."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..formats.camera import CameraModel, read_camera
from ..formats.maps import LaneMap, read_map
from ..formats.recording import RecordingWriter
from ..formats.trajectory import Trajectory
from ..results import results_folder
from .conditions import Conditions, FrameDegrader, body_vibration, get_conditions
from .imprecise import MapPerturbation, write_perturbed_map
from .motion import Drive, MotionConfig, drive
from .render import Renderer
from .world import build_world

DEFAULT_CAMERA = Path(__file__).resolve().parents[2] / "configs" / "cameras" / "kart-sim.yaml"
START_SIGMA = (0.3, 0.3, 0.05)  # m, m, rad: the prior written as start_sigma


def load_camera(camera: CameraModel | str | Path | None) -> CameraModel:
    """The simulated camera: a model, a camera.yaml path, or the default kart camera."""
    if isinstance(camera, CameraModel):
        return camera
    return read_camera(DEFAULT_CAMERA if camera is None else Path(camera))


def pick_route(lane_map: LaneMap, route: str | None):
    if not lane_map.routes:
        raise ValueError(f"map {lane_map.path}: has no routes (add 'routes: routes.geojson' to map.yaml) "
                         "so the simulator does not know where to drive")
    if route is None:
        return next(iter(lane_map.routes.values()))
    if route not in lane_map.routes:
        raise ValueError(f"map {lane_map.path}: no route {route!r}; routes are {sorted(lane_map.routes)}")
    return lane_map.routes[route]


_WORLD_CACHE: dict = {}  # the last world built: tests and demos simulate the same map repeatedly


def cached_world(lane_map: LaneMap, cond: Conditions, seed: int, route_length_m: float):
    """:func:`build_world` for this map, conditions and seed, reusing the previous call's world when
    nothing that shapes it changed (the world depends only on these, never on the drive)."""
    files = sorted(Path(lane_map.path).iterdir()) if lane_map.path is not None else []
    stamp = tuple((str(f.resolve()), f.stat().st_mtime_ns) for f in files if f.is_file())
    n_shadows = round(cond.shadows_per_100m * route_length_m / 100.0)
    key = (stamp, id(lane_map) if not stamp else None, float(lane_map.image.mean()), cond.paint_wear,
           n_shadows, cond.shadow_darkness, seed)
    if _WORLD_CACHE.get("key") != key:
        _WORLD_CACHE.clear()  # free the old world before building the new one
        rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(7)[6])
        _WORLD_CACHE.update(key=key, world=build_world(lane_map, cond, rng, route_length_m=route_length_m))
    return _WORLD_CACHE["world"]


def clear_world_cache() -> None:
    """Drop the cached world (it holds a few hundred MB for a large map)."""
    _WORLD_CACHE.clear()


def wheel_odometry(d: Drive, cond: Conditions, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) t, v, omega as wheel encoders and a gyro would measure them (scale error, bias, noise)."""
    n = len(d.t)
    scale = 1.0 + rng.normal(0, cond.odo_speed_scale)
    bias = rng.normal(0, cond.odo_yaw_rate_bias)
    v = np.maximum(0.0, d.v * scale + rng.normal(0, cond.odo_speed_sigma, n) * (d.v > 0))
    w = d.omega + bias + rng.normal(0, cond.odo_yaw_rate_sigma, n)
    return np.stack([d.t, v, w], axis=1)


def simulate(map_path: str | Path, out: str | Path, laps: float = 1.0, route: str | None = None,
             conditions: str | Conditions = "realistic", seed: int = 0,
             camera: CameraModel | str | Path | None = None, fps: float = 30.0, max_frames: int | None = None,
             start_s: float = 0.0, imprecise_map: bool | None = None, overwrite: bool = False,
             stops: bool = False, motion: MotionConfig | None = None, progress: bool = True) -> Path:
    """Render a drive over a map into a SPEC recording folder ``out``; returns ``out``.

    ``route``: a name in ``LaneMap.routes`` (default: the first). ``laps`` of a closed route (an open
    route is driven to its end), from arc length ``start_s`` m, at ``fps``, at most ``max_frames``.
    ``conditions``: a preset name (ideal, realistic, hard) or a :class:`Conditions`. ``imprecise_map``
    overrides the preset's choice of handing the localizer a perturbed copy of the map (written to
    ``out/map/``, its parameters under ``map_perturbation`` in recording.yaml; 3 cm offset and warp
    where the preset sets none). ``stops``: stand at the
    route's stop lines. Deterministic per ``seed``. Refuses a non-empty ``out`` unless ``overwrite``.
    The textured world is cached between calls with the same map, seed and world conditions
    (:func:`clear_world_cache`).
    """
    cond = get_conditions(conditions)
    if imprecise_map is not None:
        cond = cond.model_copy(update={"imprecise_map": bool(imprecise_map)})
    if cond.imprecise_map and cond.map_offset_m == 0 and cond.map_warp_m == 0:
        cond = cond.model_copy(update={"map_offset_m": 0.03, "map_warp_m": 0.03})
    if fps <= 0 or laps <= 0:
        raise ValueError(f"fps and laps must be positive, got fps={fps}, laps={laps}")
    lane_map = read_map(map_path)
    the_route = pick_route(lane_map, route)
    cam = load_camera(camera)
    folder = results_folder(out, overwrite=overwrite)
    for sub in ("frames", "map"):  # an overwritten recording must not keep frames of the old one
        if (folder / sub).is_dir():
            shutil.rmtree(folder / sub)
    rng_motion, rng_vib, rng_photo, rng_odo, rng_map = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5))

    d = drive(the_route, fps, laps, rng_motion, start_s=start_s, max_frames=max_frames, stops=stops,
              cfg=motion or MotionConfig())
    if len(d.t) < 2:
        raise ValueError(f"route {the_route.name!r}: the drive has {len(d.t)} frame(s); nothing to record")
    world = cached_world(lane_map, cond, seed, route_length_m=float(d.s[-1]))
    vib = body_vibration(d.t, d.v, cond, rng_vib)
    max_tilt = float(np.abs(vib[:, 0]).max() + np.abs(vib[:, 1]).max()) + np.deg2rad(0.5)
    renderer = Renderer(cam, world, max_tilt=max_tilt)
    degrade = FrameDegrader(cond, (cam.height, cam.width), renderer.blur_px_per_m, d.t, rng_photo)
    fmt = "png" if cond.jpeg_quality is None else "jpg"
    writer = RecordingWriter(folder, cam, name=folder.name, image_format=fmt,
                             jpeg_quality=cond.jpeg_quality or 95)

    for k in tqdm(range(len(d.t)), desc=f"simulate {the_route.name}", unit="frame", disable=not progress):
        img = renderer.render(d.poses[k], *vib[k])
        writer.add(degrade(img, k, float(d.v[k])), float(d.t[k]))

    extra = {"simulator": {"conditions": cond.model_dump(), "route": the_route.name, "laps": float(laps),
                           "fps": float(fps), "seed": int(seed), "start_s": float(start_s), "stops": bool(stops),
                           "true_map": str(Path(lane_map.path).resolve()),
                           "world_resolution_m": float(world.resolution)}}
    map_for_localizer: Path = Path(lane_map.path)
    if cond.imprecise_map:
        pert = MapPerturbation.random(cond.map_offset_m, cond.map_warp_m, rng_map)
        map_for_localizer = write_perturbed_map(lane_map, folder / "map", pert)
        extra["map_perturbation"] = pert.to_dict(lane_map)
    return writer.close(groundtruth=Trajectory(d.t, d.poses), map_path=map_for_localizer,
                        start_pose=d.poses[0], start_sigma=START_SIGMA,
                        odometry=wheel_odometry(d, cond, rng_odo), extra=extra)
