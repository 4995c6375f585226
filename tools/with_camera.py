"""A copy of a SPEC recording that uses another camera.yaml (frames and everything else linked, not copied).

    python tools/with_camera.py ../shared/data/duckietown-autobot04 configs/cameras/duckietown-autobot04.yaml \
        --out /tmp/duck-cal [--height-scale 0.89]

Writes ``OUT/recording.yaml`` (every path of the original made absolute, ``camera: camera.yaml``) and
``OUT/camera.yaml`` (the given camera; with ``--height-scale`` its mounting height z multiplied by that
factor, which scales the BEV's metric size by the same factor). For commands without a ``--camera-file``
option (``smooth``, ``odometry``, the suite runner).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from fgloc.formats import FormatError, load_yaml  # noqa: E402
from fgloc.formats.camera import read_camera, write_camera  # noqa: E402

PATH_KEYS = ("frames", "timestamps", "groundtruth", "map", "odometry")  # SPEC recording.yaml path fields


def with_camera(recording: Path, camera: Path, out: Path, height_scale: float = 1.0) -> Path:
    """Write the recording copy into ``out``; returns ``out``. Refuses a non-empty ``out`` without recording.yaml."""
    recording, out = Path(recording).resolve(), Path(out)
    meta = load_yaml(recording / "recording.yaml")
    cam = read_camera(camera)
    if height_scale != 1.0:
        if cam.extrinsics is None:
            raise FormatError(camera, "--height-scale needs 'extrinsics' in the camera file")
        cam = dataclasses.replace(cam, extrinsics=dataclasses.replace(cam.extrinsics, z=cam.extrinsics.z * height_scale))
    if out.exists() and any(out.iterdir()) and not (out / "recording.yaml").is_file():
        raise FileExistsError(f"{out} is not empty and holds no recording.yaml: refusing to write into it")
    out.mkdir(parents=True, exist_ok=True)
    for key in PATH_KEYS:
        if meta.get(key):
            meta[key] = str((recording / meta[key]).resolve()) + ("/" if str(meta[key]).endswith("/") else "")
    meta["camera"] = "camera.yaml"
    meta["name"] = meta.get("name", recording.name)
    write_camera(cam, out / "camera.yaml", comment=f"{Path(camera).resolve()}"
                 + (f", height z x {height_scale:g}" if height_scale != 1.0 else ""))
    text = f"# {recording} with camera {Path(camera).resolve()} (tools/with_camera.py)\n"
    (out / "recording.yaml").write_text(text + yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("camera", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--height-scale", type=float, default=1.0, help="multiply the camera height z by this")
    a = ap.parse_args()
    try:
        print(f"wrote {with_camera(a.recording, a.camera, a.out, a.height_scale)}")
    except (FormatError, FileExistsError) as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    main()
