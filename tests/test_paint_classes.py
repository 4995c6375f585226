"""Paint classes (pf.paint_classes): white and yellow scored apart tell a lane from its mirror image, the
oncoming lane, which one binary mask cannot; the map's labels raster (fgloc extension) and its reading."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from fgloc.bev import BevGrid
from fgloc.config import LaneConfig, ParticleConfig, config_to_yaml, load_config
from fgloc.formats import FormatError
from fgloc.formats.maps import LaneMap, read_map
from fgloc.lanes import LaneDetector, union
from fgloc.pf.filter import ParticleFilter

GRID = BevGrid(0.1, 0.6, 0.3, 0.005)
CLASSES = [{"colours": ["white"], "labels": [1]}, {"colours": ["yellow"], "labels": [2]}]
TRUE = np.array([1.0, -0.15, 0.0])    # in the right lane (driving +x): yellow centre line on its left
MIRROR = np.array([1.0, 0.15, 0.0])   # the oncoming lane's centre, same heading: white on its left


def two_lane_road() -> LaneMap:
    """A straight road along x: white edges at y = +-0.3 m, a yellow centre line at y = 0 (0.005 m/px)."""
    res = 0.005
    img = np.zeros((200, 600), np.uint8)        # x 0..3 m, y -0.5..0.5 m
    labels = np.zeros_like(img)
    m = LaneMap(img, res, (0.0, -0.5))
    for y, label in ((0.3, 1), (0.0, 2), (-0.3, 1)):
        row = int(round(m.world_to_pixel(np.array([[0.0, y]]))[0, 1]))
        img[row - 4:row + 5] = 255
        labels[row - 4:row + 5] = label
    m.labels = labels
    return m


def observed(pose_y: float) -> dict[str, np.ndarray]:
    """BEV masks per colour of the road above, seen from lane centre ``pose_y`` with heading 0."""
    H, W = GRID.shape
    rows, cols = np.mgrid[0:H, 0:W]
    y = GRID.pixel_to_vehicle(np.stack([cols, rows], -1))[..., 1] + pose_y  # map y of every BEV pixel
    band = lambda c: (np.abs(y - c) < 0.0225).astype(np.uint8) * 255  # noqa: E731
    return {"white": np.maximum(band(0.3), band(-0.3)), "yellow": band(0.0)}


def pf(road: LaneMap | None = None, **kw) -> ParticleFilter:
    return ParticleFilter(ParticleConfig(view_shape=(50, 60), blur_m=0.005, chamfer_truncate_m=0.2, **kw),
                          road or two_lane_road(), GRID)


def test_a_binary_mask_cannot_tell_the_lane_from_its_mirror_but_the_classes_can():
    obs = observed(TRUE[1])
    binary = union(obs, ["white", "yellow"])
    d = pf().distances(binary, np.array([TRUE, MIRROR]))
    assert abs(d[0] - d[1]) < 0.01                          # the mirror image fits as well
    f = pf(paint_classes=CLASSES)
    dc = f.distances(binary, np.array([TRUE, MIRROR]), class_masks=[obs["white"], obs["yellow"]])
    assert dc[0] < 0.05 and dc[1] > 0.5                     # measured 0.009 / 1.0
    assert np.allclose(f.distances(binary, np.array([TRUE, MIRROR])), d)  # no class masks: the binary chamfer


def test_update_with_classes_keeps_the_right_lane_only():
    """A cloud over both lanes, one update: with classes the oncoming lane's particles are gone, with one
    binary mask both lanes keep theirs."""
    obs = observed(TRUE[1])
    binary = union(obs, ["white", "yellow"])
    share = {}
    for name, kw in (("binary", {}), ("classes", {"paint_classes": CLASSES})):
        f = pf(n_init=400, temperature=0.02, **kw)
        f.init(np.array([1.0, 0.0, 0.0]), np.array([0.01, 0.2, 0.01]))  # both lanes equally likely
        f.update(binary, class_masks=[obs["white"], obs["yellow"]])
        w = f.weights / f.weights.sum()
        share[name] = float(w[np.abs(f.poses[:, 1] - MIRROR[1]) < 0.05].sum())
    assert share["binary"] > 0.2 and share["classes"] < 0.02, share


def test_a_class_scored_only_near_ignores_its_far_paint():
    """A stop line (label 3) across the right lane that the camera does not report (far red read as another
    colour): scored over the whole view it costs every pose that sees it, so the PF prefers poses behind it;
    with the class's ``max_ahead_m`` it costs only where it lies nearer than that."""
    road = two_lane_road()
    for x in (1.5, 2.5):                        # two bars, 1 m apart along the right lane
        (c0, r0), (c1, r1) = road.world_to_pixel(np.array([[x - 0.02, -0.3], [x + 0.02, 0.0]])).round().astype(int)
        road.image[min(r0, r1):max(r0, r1) + 1, c0:c1 + 1] = 255
        road.labels[min(r0, r1):max(r0, r1) + 1, c0:c1 + 1] = 3
    obs = observed(TRUE[1])                     # the lines only: no bar in view
    masks = [obs["white"], obs["yellow"], obs["white"]]
    far, out_of_view, near = (np.array([x, TRUE[1], 0.0]) for x in (1.0, 0.88, 2.25))  # bar 0.5, 0.62, 0.25 ahead
    poses = np.array([far, out_of_view, near])
    d = {}
    for limit in (None, 0.4):
        classes = CLASSES + [{"colours": ["white"], "labels": [3], "max_ahead_m": limit}]
        d[limit] = pf(road, paint_classes=classes).distances(obs["white"], poses, class_masks=masks)
    assert d[None][0] > d[None][1] + 0.02       # the far bar unseen: the pose behind it wins
    assert abs(d[0.4][0] - d[0.4][1]) < 0.005   # scored only near: no pull back
    assert d[0.4][2] > d[0.4][1] + 0.02         # a bar 0.25 m ahead that is not seen still costs


def test_the_observed_paint_term_charges_a_pose_that_leaves_seen_paint_unexplained():
    """A stop line (white class, as Duckietown's red) seen 0.5 m ahead but read as yellow: the map-to-observed
    chamfer finds its map paint unmatched at the true pose and prefers a pose 0.12 m behind, where the line's
    map paint lies just beyond the view. The observed-paint term (pf.observed_weight) charges that pose for
    the seen line no map paint explains (0.12 m off: 0.6 of the truncation on 23 % of the observed paint)."""
    road = two_lane_road()
    (c0, r0), (c1, r1) = road.world_to_pixel(np.array([[1.48, -0.3], [1.52, 0.0]])).round().astype(int)
    road.image[min(r0, r1):max(r0, r1) + 1, c0:c1 + 1] = 255
    road.labels[min(r0, r1):max(r0, r1) + 1, c0:c1 + 1] = 1
    obs = observed(TRUE[1])
    xy = GRID.vehicle_points()
    bar = ((np.abs(xy[..., 0] - 0.5) < 0.02) & (np.abs(xy[..., 1]) < 0.15)).astype(np.uint8) * 255
    yellow = np.maximum(obs["yellow"], bar)                          # the line, in the wrong colour
    binary = np.maximum(obs["white"], yellow)
    true, behind = np.array([1.0, TRUE[1], 0.0]), np.array([0.88, TRUE[1], 0.0])  # line 0.5 and 0.62 m ahead
    d = {w: pf(road, paint_classes=CLASSES, observed_weight=w).distances(
        binary, np.array([true, behind]), class_masks=[obs["white"], yellow]) for w in (0.0, 3.0)}
    assert d[0.0][1] < d[0.0][0] - 0.1         # map paint against the observation alone: the pose behind wins
    assert d[3.0][0] < d[3.0][1] - 0.02        # with the seen paint against the map: the true pose


def test_the_likelihood_field_is_the_truncated_distance_to_the_nearest_map_paint():
    from fgloc.pf.similarity import LikelihoodField
    field = LikelihoodField(two_lane_road(), truncate_m=0.2)       # white at y = +-0.3, yellow at 0 (9 px wide)
    level, turned = np.array([[1.0, -0.15, 0.0]]), np.array([[1.0, -0.15, np.pi / 2]])
    on_white, between = np.array([[0.2, -0.15]]), np.array([[0.2, -0.075]])
    assert field.distance(on_white, level)[0] < 0.05                # map (1.2, -0.3)
    assert field.distance(between, level)[0] == pytest.approx((0.075 - 0.0225) / 0.2, abs=0.03)  # 5 cm off yellow
    assert field.distance(np.array([[5.0, 0.0]]), level)[0] == 1.0  # off the map
    assert field.distance(np.array([[0.15, 0.0]]), turned)[0] < 0.05  # looking along +y: map (1.0, 0.0), yellow
    assert field.distance(np.array([[0.0, 0.2]]), turned)[0] == pytest.approx((0.15 - 0.0225) / 0.2, abs=0.03)
    #                          0.2 m to its left: map (0.8, -0.15), mid-lane


def test_classes_need_chamfer_labels_and_known_colours():
    with pytest.raises(ValueError, match="chamfer"):
        pf(paint_classes=CLASSES, similarity="hog-l2")
    road = two_lane_road()
    road.labels = None
    with pytest.raises(ValueError, match="no paint classes"):
        ParticleFilter(ParticleConfig(paint_classes=CLASSES), road, GRID)
    lanes = LaneDetector(LaneConfig(preset="duckietown"))
    bev = np.zeros((*GRID.shape, 3), np.uint8)
    with pytest.raises(ValueError, match="blue"):
        lanes.class_masks(bev, None, [["white"], ["blue"]])
    mask, per = lanes.class_masks(bev, None, [["white", "red"], ["yellow"]])
    assert mask.shape == GRID.shape and len(per) == 2


def test_labels_are_read_beside_the_map_or_from_map_yaml(tmp_path):
    road = two_lane_road()
    cv2.imwrite(str(tmp_path / "lanes.png"), road.image)
    (tmp_path / "map.yaml").write_text("image: lanes.png\nresolution: 0.005\norigin: [0.0, -0.5, 0.0]\n")
    assert read_map(tmp_path).labels is None                            # SPEC map: no classes
    cv2.imwrite(str(tmp_path / "labels.png"), road.labels)
    m = read_map(tmp_path)
    assert np.array_equal(m.labels, road.labels)                        # labels.png beside it
    assert np.array_equal(m.paint_of([2]).image > 0, road.labels == 2)  # only the yellow paint
    cv2.imwrite(str(tmp_path / "classes.png"), road.labels[:, :100])
    (tmp_path / "map.yaml").write_text("image: lanes.png\nresolution: 0.005\norigin: [0.0, -0.5, 0.0]\n"
                                       "labels: classes.png\n")
    with pytest.raises(FormatError, match="labels"):                    # named, and on another grid
        read_map(tmp_path)


def test_paint_classes_survive_the_config_round_trip(tmp_path):
    from fgloc.config import PipelineConfig
    cfg = PipelineConfig.model_validate({"pf": {"paint_classes": CLASSES}})
    path = tmp_path / "c.yaml"
    path.write_text(config_to_yaml(cfg))
    assert load_config(path).pf.paint_classes == cfg.pf.paint_classes


def test_chamfer_distances_repeat_to_the_bit_on_a_real_frame():
    """The same mask and poses give the same distances on every call (cv2.distanceTransform's precise mask
    did not: 1e-6 px apart on this frame's yellow mask, which the Duckietown run amplified)."""
    from conftest import REPO, data_path

    from fgloc.bev import BevWarper
    from fgloc.formats.recording import read_recording
    from fgloc.pipeline import start_of
    rec = read_recording(data_path("duckietown-autobot04"))
    cfg = load_config(REPO / "configs" / "duckietown.yaml")
    grid = BevGrid.from_config(cfg.bev)
    warper = BevWarper(rec.camera, grid)
    mask, class_masks = LaneDetector(cfg.lanes).class_masks(warper.warp(rec[0].image), warper.valid,
                                                            [c.colours for c in cfg.pf.paint_classes])
    pose0, _ = start_of(rec, cfg)
    poses = pose0 + np.random.default_rng(0).normal(0, 0.02, (300, 3))
    f = ParticleFilter(cfg.pf, rec.load_map(), grid, valid=warper.valid)
    runs = [f.distances(mask, poses, warper.valid, class_masks) for _ in range(10)]
    assert all(np.array_equal(runs[0], r) for r in runs[1:])
