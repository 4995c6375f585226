"""Fault injection (fgloc.faults) and the fault checks, on a small synthetic recording made here."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from fgloc.camera import project_vehicle_points
from fgloc.cli import app
from fgloc.faults import (
    Fault,
    FrameMonitor,
    _pixel_ground,
    apply_faults,
    check_time_step,
    frame_quality,
    occluder_box,
    pitch_lut,
    read_faults,
    repair_timestamps,
)
from fgloc.formats import FormatError
from fgloc.formats.camera import CameraModel, Extrinsics
from fgloc.formats.maps import LaneMap, read_map, write_map
from fgloc.formats.recording import RecordingWriter, read_recording
from fgloc.formats.trajectory import Trajectory
from fgloc.geometry import transform_points

N_FRAMES, FPS, SPEED = 40, 30.0, 6.0
CAM = CameraModel(160, 120, np.array([[90.0, 0, 80], [0, 90, 60], [0, 0, 1]]), np.array([-0.03, 0.005, 0, 0, 0]),
                  Extrinsics(0.5, 0.0, 1.2, 0.0, 0.4, 0.0))


def make_map() -> LaneMap:
    """30 x 10 m at 0.05 m/px, solid lines at y = +-1.5 m (0.1 m wide)."""
    res, w, h = 0.05, 600, 200
    img = np.zeros((h, w), np.uint8)
    for y in (-1.5, 1.5):
        row = round(h - (y + 5.0) / res - 0.5)
        img[row - 1:row + 1] = 255
    return LaneMap(img, res, (0.0, -5.0))


def render(lane_map: LaneMap, pose, texture: np.ndarray) -> np.ndarray:
    """Ground under every pixel (paint bright, asphalt textured), sky above the horizon."""
    ground, ok = _pixel_ground(CAM)
    cr = lane_map.world_to_pixel(transform_points(pose, ground)).astype(np.float32)
    paint = cv2.remap(lane_map.image, cr[..., 0], cr[..., 1], cv2.INTER_NEAREST, borderValue=0)
    tex = cv2.remap(texture, cr[..., 0], cr[..., 1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_REFLECT)
    img = np.where(paint > 0, 230, tex).astype(np.uint8)
    img[~ok] = 180
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


@pytest.fixture(scope="module")
def rec_path(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    lane_map = make_map()
    write_map(lane_map, root / "map")
    texture = np.random.default_rng(1).integers(30, 90, lane_map.image.shape).astype(np.uint8)
    t = np.arange(N_FRAMES) / FPS
    poses = np.stack([2.0 + SPEED * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    w = RecordingWriter(root / "rec", CAM, image_format="png")
    for ti, p in zip(t, poses):
        w.add(render(lane_map, p, texture), ti)
    return w.close(groundtruth=Trajectory(t, poses), map_path=root / "map", start_pose=poses[0],
                   start_sigma=[0.3, 0.3, 0.05])


def test_parse_fault_specs():
    f = Fault.parse("black:start=5,count=3")
    assert f.kind == "black" and f.params == {"start": 5.0, "count": 3.0}
    with pytest.raises(ValueError, match="unknown kind 'glare'"):
        Fault.parse("glare:start=1")
    with pytest.raises(ValueError, match="unknown parameter 'gain' for black"):
        Fault.parse("black:gain=2")
    with pytest.raises(ValueError, match="parameter 'count' should be a number"):
        Fault.parse("drop:count=many")


def test_time_checks_and_repair():
    assert check_time_step(None, 0.0).kind == "first"
    assert check_time_step(1.0, 1.0).kind == "duplicate" and not check_time_step(1.0, 1.0).usable
    assert check_time_step(1.0, 0.9).kind == "backwards"
    c = check_time_step(1.0, 1.2, nominal_dt=0.033)
    assert c.kind == "gap" and c.dt == pytest.approx(0.2, abs=1e-12)
    assert check_time_step(1.0, 1.04, nominal_dt=0.033).kind == "ok"
    keep, dropped = repair_timestamps([0.0, 0.1, 0.1, 0.3, 0.2, 0.4])
    assert keep.tolist() == [0, 1, 3, 5]
    assert [d["frame"] for d in dropped] == [2, 4] and "duplicate" in dropped[0]["reason"]


def test_frame_quality_flags_each_fault():
    rng = np.random.default_rng(0)
    img = rng.integers(40, 120, (240, 320, 3)).astype(np.uint8)
    good = frame_quality(img)
    assert good.ok and good.sharpness > 1000
    assert frame_quality(np.zeros_like(img)).problems[0].startswith("black")
    assert frame_quality(cv2.convertScaleAbs(img, alpha=4, beta=60)).problems[0].startswith("overexposed")
    blurred = frame_quality(cv2.blur(img, (1, 41)), reference_sharpness=good.sharpness)
    assert blurred.problems[0].startswith("blurred") and blurred.sharpness < 0.1 * good.sharpness
    boxed = img.copy()
    boxed[100:200, 100:220] = 25
    q = frame_quality(boxed)
    assert q.problems[0].startswith("occluded") and q.flat == pytest.approx(0.33, abs=0.05)
    assert q.usable and not q.ok  # only occlusion: FrameMonitor(occluded_usable=True) lets it through


def test_occluder_region_is_masked_not_blinded(rec_path, tmp_path):
    """An occluded frame stays usable, with the occluder's region (edges included, for VO to keep
    out of) and little else; ``occluded_usable=False`` makes it blind instead."""
    out = apply_faults(rec_path, tmp_path / "occ", ["occluder:start=5,count=3"], progress=False)
    rec = read_recording(out)
    u0, v0, u1, v1 = read_faults(out)["faults"][0]["params"]["box"]
    mon, blind = FrameMonitor(), FrameMonitor(occluded_usable=False)
    for k in range(5):
        assert mon.check(rec[k].image, rec[k].t).occluded is None
        blind.check(rec[k].image, rec[k].t)
    c, b = mon.check(rec[5].image, rec[5].t), blind.check(rec[5].image, rec[5].t)
    assert c.events[0].startswith("occluded") and c.use_image and not b.use_image
    region = c.occluded
    assert region.shape == rec[5].image.shape[:2]
    assert region[v0:v1, u0:u1].all()                                # the box ...
    assert region[max(v0 - 3, 0):v1, max(u0 - 3, 0):u1 + 3].all()    # ... with its edges
    outside = _pixel_ground(CAM, max_range=10.0)[1]                  # the ground the BEV sees
    outside[max(v0 - 12, 0):, max(u0 - 12, 0):u1 + 12] = False
    assert region[outside].mean() < 0.02                             # textured road and paint stay
    plain = FrameMonitor(detect_occluders=False)  # a plain floor: no occluder check at all
    for k in range(6):
        p = plain.check(rec[k].image, rec[k].t)
    assert p.occluded is None and p.use_image and not any(e.startswith("occluded") for e in p.events)


def test_pixel_ground_matches_projection():
    pts = np.array([[3.0, 0.5, 0.0], [5.0, -1.0, 0.0], [8.0, 2.0, 0.0]])
    uv, _ = project_vehicle_points(CAM, pts)
    ground, ok = _pixel_ground(CAM)
    for (u, v), p in zip(uv, pts):
        col, row = round(u), round(v)
        assert ok[row, col]
        # one pixel is about depth / f ~ 0.1 m at 8 m: compare within a pixel's footprint
        np.testing.assert_allclose(ground[row, col], p[:2], atol=0.02 * p[0])


def test_pitch_lut_is_the_pitched_camera():
    deg = 2.0
    pitched = CAM.with_extrinsics(pitch=CAM.extrinsics.pitch + np.deg2rad(deg))
    pts = np.array([[4.0, 0.0, 0.0], [6.0, 1.0, 0.0], [10.0, -2.0, 0.0]])
    uv_old, _ = project_vehicle_points(CAM, pts)
    uv_new, _ = project_vehicle_points(pitched, pts)
    assert np.all(uv_new[:, 1] < uv_old[:, 1] - 2)  # pitching down moves the road up in the image
    mx, my = pitch_lut(CAM, deg)
    for (un, vn), (uo, vo) in zip(uv_new, uv_old):
        # bilinear look-up of the LUT at the new pixel gives the old pixel, within 0.1 px
        src_u = cv2.getRectSubPix(mx, (1, 1), (float(un), float(vn)))[0, 0]
        src_v = cv2.getRectSubPix(my, (1, 1), (float(un), float(vn)))[0, 0]
        assert abs(src_u - uo) < 0.1 and abs(src_v - vo) < 0.1


def test_occluder_box_covers_the_vehicle():
    u0, v0, u1, v1 = occluder_box(CAM, 3.0, 1.6, 1.4)
    uv, _ = project_vehicle_points(CAM, np.array([[3.0, 0.8, 0.0], [3.0, -0.8, 1.4], [3.0, 0.0, 0.7]]))
    assert np.all((uv[:, 0] >= u0 - 1) & (uv[:, 0] <= u1 + 1) & (uv[:, 1] >= v0 - 1) & (uv[:, 1] <= v1 + 1))
    assert 0.3 * CAM.width < u1 - u0 < 0.8 * CAM.width


def test_timeline_faults(rec_path, tmp_path):
    out = apply_faults(rec_path, tmp_path / "a", ["gap:start=10,count=5", "drop:start=20,count=6,every=2"],
                       progress=False)
    rec = read_recording(out)
    assert len(rec) == N_FRAMES - 5 - 3
    dt = np.diff(rec.timestamps)
    assert dt.max() == pytest.approx(6 / FPS, abs=1e-5)          # the 5-frame gap: 6 intervals
    assert int(np.sum(np.isclose(dt, 2 / FPS, atol=1e-5))) == 3  # three sporadic drops
    assert (out / "frames" / "000000.png").is_symlink()
    doc = read_faults(out)
    assert doc["faults"][0]["kind"] == "gap" and doc["faults"][0]["source_frames"] == [10, 14]
    assert doc["faults"][0]["s_m"][0] == pytest.approx(10 * SPEED / FPS, abs=1e-3)


def test_duplicate_and_reorder_refused_then_repaired(rec_path, tmp_path):
    out = apply_faults(rec_path, tmp_path / "dup", ["duplicate:start=7"], progress=False)
    with pytest.raises(FormatError, match=r"row 10: timestamp .* not after the previous one"):
        read_recording(out)
    out = apply_faults(rec_path, tmp_path / "reo", ["reorder:start=12"], progress=False)
    with pytest.raises(FormatError, match=r"row 15: timestamp 0.4 is not after"):
        read_recording(out)
    out = apply_faults(rec_path, tmp_path / "fix", ["duplicate:start=7", "reorder:start=12"],
                       timestamp_policy="repair", progress=False)
    rec = read_recording(out)
    assert len(rec) == N_FRAMES - 1  # +1 duplicate, -1 duplicate, -1 the late frame 12
    doc = read_faults(out)
    assert [r["source_frame"] for r in doc["repaired"]] == [7, 12]


def test_image_faults(rec_path, tmp_path):
    out = apply_faults(rec_path, tmp_path / "img", ["black:start=3,count=2", "overexpose:start=6,count=1",
                                                     "corrupt:start=9,count=2", "blur:start=12,count=1"],
                       progress=False)
    rec = read_recording(out)
    assert int(rec[3].image.max()) == 0 and int(rec[4].image.max()) == 0
    assert np.mean(rec[6].image >= 250) > 0.5
    frames = list(rec.frames())
    assert rec.skipped == [9, 10] and len(frames) == N_FRAMES - 2
    mon = FrameMonitor()
    flagged = {f.index: mon.check(f.image, f.t).events for f in frames}
    assert flagged[3][0].startswith("black") and flagged[6][0].startswith("overexposed")
    assert flagged[11][0].startswith("time gap")         # the two unreadable frames leave a gap
    assert flagged[12][-1].startswith("blurred")
    assert sum(bool(v) for v in flagged.values()) == 5   # nothing else flagged
    again = FrameMonitor()
    checks = [again.check(im, t) for im, t in [(rec[0].image, 0.0), (rec[1].image, 0.0), (None, 0.05), (rec[3].image, 0.1)]]
    assert [(c.use_frame, c.use_image) for c in checks] == [(True, True), (False, False), (False, False), (True, False)]
    assert checks[1].events[0].startswith("duplicate timestamp") and checks[2].events[0].startswith("unreadable")


def test_paint_erased_only_in_the_stretch(rec_path, tmp_path):
    out = apply_faults(rec_path, tmp_path / "paint", ["paint:s=2.0,length=2.0"], progress=False)
    src, rec = read_recording(rec_path), read_recording(out)
    doc = read_faults(out)["faults"][0]
    assert doc["source_frames"] == [10, 19]
    def bright(im):
        return int(np.count_nonzero(im[..., 0] >= 200))
    # the stretch is x in [4, 6] m; frame 5 stands at x = 3 m and sees it close ahead: there the
    # paint is gone, farther on (x > 6.5 m) it is untouched
    ground, ok = _pixel_ground(CAM)
    xs = transform_points(src.groundtruth.poses[5], ground)[..., 0]
    near, far = (ok & (xs > 4.3) & (xs < 5.7))[..., None], (ok & (xs > 6.5))[..., None]
    assert bright(src[5].image * near) > 20 and bright(rec[5].image * near) == 0
    assert bright(rec[5].image * far) == bright(src[5].image * far) > 20
    assert np.array_equal(src[39].image, rec[39].image)   # past the stretch: untouched (symlinked)


def test_map_faults(rec_path, tmp_path):
    out = apply_faults(rec_path, tmp_path / "map", ["map-shift:dx=0.0,dy=0.25", "map-wrong:s=4,length=3,shift=0.5"],
                       progress=False)
    rec = read_recording(out)
    assert rec.map_path == (out / "map").resolve()
    orig, faulty = make_map(), read_map(rec.map_path)

    def line_rows(img, col):
        return np.flatnonzero(img[:, col] > 127)
    res = orig.resolution
    # outside the wrong stretch the whole map moved 0.25 m north (5 rows up)
    np.testing.assert_allclose(line_rows(faulty.image, 20).mean(), line_rows(orig.image, 20).mean() - 0.25 / res, atol=0.6)
    # inside it (x = 2 + 4 .. 7 m, col ~ 150) also 0.5 m left (north) of that
    np.testing.assert_allclose(line_rows(faulty.image, 150).mean(), line_rows(orig.image, 150).mean() - 0.75 / res, atol=0.6)


def test_cli_faults(rec_path, tmp_path):
    r = CliRunner().invoke(app, ["faults", str(rec_path), "--out", str(tmp_path / "c"), "--fault", "black:start=2",
                                 "--fault", "duplicate:start=5", "--repair"])
    assert r.exit_code == 0, r.output
    assert len(read_recording(tmp_path / "c")) == N_FRAMES
    r = CliRunner().invoke(app, ["faults", str(rec_path), "--out", str(tmp_path / "c"), "--fault", "black"])
    assert r.exit_code == 1 and "already exists" in r.output
    r = CliRunner().invoke(app, ["faults", str(rec_path), "--out", str(tmp_path / "d"), "--fault", "fog"])
    assert r.exit_code == 1 and "unknown kind 'fog'" in r.output


def test_video_source_is_rewritten_as_images(rec_path, tmp_path):
    src = read_recording(rec_path)
    video = tmp_path / "v" / "video.avi"
    video.parent.mkdir()
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (CAM.width, CAM.height))
    if not w.isOpened():
        pytest.skip("OpenCV cannot write MJPG video here")
    for i in range(10):
        w.write(src[i].image)
    w.release()
    (tmp_path / "v" / "camera.yaml").write_text((rec_path / "camera.yaml").read_text())
    (tmp_path / "v" / "timestamps.csv").write_text("frame,t\n" + "".join(f"{i},{i / FPS:.6f}\n" for i in range(10)))
    (tmp_path / "v" / "recording.yaml").write_text("camera: camera.yaml\nframes: video.avi\ntimestamps: timestamps.csv\n")
    out = apply_faults(tmp_path / "v", tmp_path / "vf", ["black:start=4,count=1"], progress=False)
    rec = read_recording(out)
    assert len(rec) == 10 and int(rec[4].image.max()) == 0
    assert np.abs(rec[2].image.astype(int) - src[2].image.astype(int)).mean() < 8  # MJPG-compressed copy


# --- long runs: bounded state -----------------------------------------------------------------------

def test_online_backend_state_stays_bounded():
    """A sliding window must bound memory: the solver's factor slots (marginalised factors' slots are
    reused) and the back end's bookkeeping stay flat however long the run, key indices stay valid."""
    from fgloc.backend.isam import OnlineGraph, Tail
    from fgloc.config import BackendConfig

    g = OnlineGraph(BackendConfig(window=0.5), history=40)
    g.add_prior(0.0, np.zeros(3), np.eye(3) * 0.01)
    sizes = []
    for k in range(1, 400):
        t = k / 30
        g.add_odometry(t, np.array([0.2, 0.0, 0.01]), np.eye(3) * 1e-4)
        g.add_measurement(t, g._pred + 0.01, np.eye(3) * 0.01)
        pose, cov = g.estimate()
        sizes.append(g.solver.smoother.getFactors().size())
    assert np.all(np.isfinite(pose)) and np.all(np.isfinite(cov))
    assert max(sizes[200:]) <= max(sizes[100:200])       # slots reused: no growth after the window fills
    assert len(g.frames) == len(g.key_times) == 400 and g.n_keys == 400
    assert len(list(g.frames)) == 40 and len(g.latency_ms) == 40
    assert g.key_times[399] == pytest.approx(399 / 30) and g.key_times[-1] == g.key_times[399]
    with pytest.raises(IndexError, match="no longer kept"):
        g.key_times[0]
    tail = Tail(2)
    for x in "abc":
        tail.append(x)
    assert (len(tail), tail[1], tail[2], tail[-2], list(tail)) == (3, "b", "c", "b", ["b", "c"])


def test_localizer_bridges_a_blind_spell_as_a_gap(rec_path, tmp_path):
    """Through the real Localizer: 0.4 s of black frames (longer than ``pf.gap_min_s``) are flagged
    frame by frame, the covariance grows on every one of them, nothing is NaN, and the first good frame
    starts a new VO chain (no step across the spell)."""
    from fgloc.config import load_config
    from fgloc.localizer import Localizer

    out = apply_faults(rec_path, tmp_path / "blk", ["black:start=10,count=12"], progress=False)
    rec = read_recording(out)
    cfg = load_config(None, [])
    assert 12 / FPS > cfg.pf.gap_min_s
    loc = Localizer(cfg, rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma)
    ests = [loc.process(f.image, f.t) for f in rec.frames()]
    assert all(np.all(np.isfinite(e.pose)) and np.all(np.isfinite(e.cov)) for e in ests)
    assert all(e.events and e.events[0].startswith("black") for e in ests[10:22])
    sig = np.array([np.trace(e.cov[:2, :2]) for e in ests])
    assert np.all(np.diff(sig[9:22]) > 0)                  # grows on every blind frame
    assert ests[22].odometry is None and ests[23].odometry is not None
