"""Fuzzing every reader of fgloc.formats: random, mutated and truncated YAML / CSV / TUM / GeoJSON /
PNG inputs must either read or raise FormatError, never another exception. Seeded, so a failure
repeats; each case's input is in the assertion message."""
from __future__ import annotations

import json
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from fgloc.formats import FormatError
from fgloc.formats.camera import read_camera
from fgloc.formats.maps import read_map
from fgloc.formats.recording import read_odometry, read_recording, read_timestamps
from fgloc.formats.trajectory import read_cov_csv, read_tum

CASES = 120  # per reader and mutation family; the whole file runs in a few seconds

CAMERA = {"model": "pinhole", "width": 64, "height": 48, "K": [50.0, 0, 32, 0, 50, 24, 0, 0, 1],
          "dist": [-0.05, 0.01, 0, 0, 0], "extrinsics": {"x": 0.5, "y": 0, "z": 1.2, "roll": 0, "pitch": 0.4, "yaw": 0}}
TIMESTAMPS = "frame,t\n0,0.000000\n1,0.033333\n2,0.066667\n"
ODOMETRY = "t,v,omega\n0.0,1.0,0.1\n0.1,1.1,0.0\n0.2,1.2,-0.1\n"
TUM = "# t x y z qx qy qz qw\n0.0 1 2 0 0 0 0 1\n0.1 1.1 2 0 0 0 0.0499792 0.9987503\n"
COV = ("t,x,y,yaw,cov_xx,cov_xy,cov_xyaw,cov_yy,cov_yyaw,cov_yawyaw\n"
       "0.0,1,2,0,0.01,0,0,0.01,0,0.001\n0.1,1.1,2,0.1,0.01,0,0,0.01,0,0.001\n")
LANES = {"type": "FeatureCollection", "features": [
    {"type": "Feature", "properties": {"kind": "solid", "width": 0.1},
     "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 0]]}}]}
ROUTES = {"type": "FeatureCollection", "features": [
    {"type": "Feature", "properties": {"name": "lap", "closed": True},
     "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 0], [1, 1]]}}]}
MAP = {"image": "lanes.png", "resolution": 0.05, "origin": [0.0, 0.0, 0.0], "negate": 0,
       "vector": "lanes.geojson", "routes": "routes.geojson", "road": "road.png"}
RECORDING = {"name": "r", "camera": "camera.yaml", "frames": "frames/", "timestamps": "timestamps.csv",
             "groundtruth": "gt.tum", "map": "map/map.yaml", "start_pose": [1.0, 2.0, 0.0],
             "start_sigma": [0.3, 0.3, 0.05], "odometry": "odometry.csv"}

# values a mutated YAML/JSON field may take
ODD_VALUES = [None, "", "x", "../nowhere", 0, -1, 1e308, float("nan"), True, [], [1], ["a", "b"], [[1, 2], [3]],
              {}, {"a": 1}, [None], 3.5, "1,2", [1, 2, 3, 4, 5, 6, 7, 8, 9, 10], [0] * 9]


def png_bytes(h=20, w=30) -> bytes:
    img = np.zeros((h, w), np.uint8)
    img[5:7] = 255
    return cv2.imencode(".png", img)[1].tobytes()


def mutate_bytes(data: bytes, rng: np.random.Generator) -> bytes:
    """Truncate, flip, insert or delete bytes, or splice in random text."""
    b = bytearray(data)
    op = rng.integers(5)
    if op == 0 and b:
        return bytes(b[: rng.integers(len(b))])
    if op == 1 and b:
        for _ in range(rng.integers(1, 6)):
            b[rng.integers(len(b))] = rng.integers(256)
        return bytes(b)
    if op == 2:
        pos = rng.integers(len(b) + 1)
        junk = rng.choice(list(b",.:-[]{}#\n\t 0123456789eE+naNinf\"'\x00\xff"), rng.integers(1, 12))
        return bytes(b[:pos]) + bytes(junk.astype(np.uint8)) + bytes(b[pos:])
    if op == 3 and b:
        a = rng.integers(len(b))
        return bytes(b[:a] + b[a + rng.integers(1, 10):])
    return bytes(rng.integers(0, 256, rng.integers(0, 200), dtype=np.uint8))


def mutate_tree(tree, rng: np.random.Generator):
    """Replace, drop or add one field anywhere in a YAML/JSON tree."""
    tree = json.loads(json.dumps(tree))
    node = tree
    while True:
        keys = list(node.keys()) if isinstance(node, dict) else list(range(len(node))) if isinstance(node, list) else []
        if not keys:
            break
        k = keys[rng.integers(len(keys))]
        child = node[k]
        if isinstance(child, (dict, list)) and child and rng.random() < 0.6:
            node = child
            continue
        op = rng.integers(3)
        if op == 0 and isinstance(node, dict):
            del node[k]
        elif op == 1 and isinstance(node, dict):
            node["extra_" + str(rng.integers(100))] = ODD_VALUES[rng.integers(len(ODD_VALUES))]
        else:
            node[k] = ODD_VALUES[rng.integers(len(ODD_VALUES))]
        break
    return tree


def check(reader, path: Path, what: str) -> None:
    try:
        reader(path)
    except FormatError:
        pass
    except Exception as e:  # noqa: BLE001 -- the point of the test
        pytest.fail(f"{reader.__name__} raised {type(e).__name__}: {e}\n{what}")


def dump_yaml(tree) -> str:
    return yaml.safe_dump(tree, sort_keys=False, allow_unicode=True)


TEXT_READERS = [(read_timestamps, "timestamps.csv", TIMESTAMPS), (read_odometry, "odometry.csv", ODOMETRY),
                (read_tum, "t.tum", TUM), (read_cov_csv, "t.csv", COV), (read_camera, "camera.yaml", dump_yaml(CAMERA))]


@pytest.mark.parametrize("reader,name,text", TEXT_READERS, ids=[r[1] for r in TEXT_READERS])
def test_text_readers_bytes(tmp_path, reader, name, text):
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    path = tmp_path / name
    path.write_text(text)
    reader(path)  # the valid file reads
    for i in range(CASES):
        data = mutate_bytes(text.encode(), rng)
        path.write_bytes(data)
        check(reader, path, f"case {i}: {data!r}")


def test_camera_fields(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "camera.yaml"
    for i in range(CASES):
        tree = mutate_tree(CAMERA, rng)
        path.write_text(dump_yaml(tree))
        check(read_camera, path, f"case {i}: {tree!r}")


def write_map_folder(folder: Path, map_yaml=MAP, lanes=LANES, routes=ROUTES, png=None, road=None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "map.yaml").write_text(map_yaml if isinstance(map_yaml, str) else dump_yaml(map_yaml))
    (folder / "lanes.geojson").write_bytes(lanes if isinstance(lanes, bytes) else json.dumps(lanes).encode())
    (folder / "routes.geojson").write_bytes(routes if isinstance(routes, bytes) else json.dumps(routes).encode())
    (folder / "lanes.png").write_bytes(png if png is not None else png_bytes())
    (folder / "road.png").write_bytes(road if road is not None else png_bytes())
    return folder


def test_map_files(tmp_path):
    rng = np.random.default_rng(2)
    read_map(write_map_folder(tmp_path / "ok"))
    for i in range(CASES):
        folder = tmp_path / f"m{i % 4}"
        which = i % 6
        if which == 0:
            args = {"map_yaml": mutate_tree(MAP, rng)}
        elif which == 1:
            args = {"map_yaml": mutate_bytes(dump_yaml(MAP).encode(), rng).decode("latin-1")}
        elif which == 2:
            args = {"lanes": mutate_tree(LANES, rng) if rng.random() < 0.6 else mutate_bytes(json.dumps(LANES).encode(), rng)}
        elif which == 3:
            args = {"routes": mutate_tree(ROUTES, rng) if rng.random() < 0.6 else mutate_bytes(json.dumps(ROUTES).encode(), rng)}
        elif which == 4:
            args = {"png": mutate_bytes(png_bytes(), rng)}
        else:
            args = {"road": mutate_bytes(png_bytes(), rng) if rng.random() < 0.5 else png_bytes(21, 30)}
        check(read_map, write_map_folder(folder, **args), f"case {i}: {args!r}")


def test_recording_files(tmp_path):
    rng = np.random.default_rng(3)

    def folder_with(k: int, rec_yaml=RECORDING, ts=TIMESTAMPS, n_frames=3) -> Path:
        root = tmp_path / f"r{k}"
        (root / "frames").mkdir(parents=True, exist_ok=True)
        for p in (root / "frames").iterdir():
            p.unlink()
        for j in range(n_frames):
            (root / "frames" / f"{j:06d}.png").write_bytes(png_bytes(48, 64))
        (root / "recording.yaml").write_text(rec_yaml if isinstance(rec_yaml, str) else dump_yaml(rec_yaml))
        (root / "camera.yaml").write_text(dump_yaml(CAMERA))
        (root / "timestamps.csv").write_text(ts)
        (root / "gt.tum").write_text(TUM)
        (root / "odometry.csv").write_text(ODOMETRY)
        write_map_folder(root / "map")
        return root

    read_recording(folder_with(99))
    for i in range(CASES):
        which = i % 3
        if which == 0:
            args = {"rec_yaml": mutate_tree(RECORDING, rng)}
        elif which == 1:
            args = {"rec_yaml": mutate_bytes(dump_yaml(RECORDING).encode(), rng).decode("latin-1")}
        else:
            args = {"ts": mutate_bytes(TIMESTAMPS.encode(), rng).decode("latin-1"), "n_frames": int(rng.integers(0, 5))}
        check(read_recording, folder_with(i % 4, **args), f"case {i}: {args!r}")
