"""Results folders you can find again: ``results/<timestamp>-<name>/`` with a ``latest`` link,
the config written beside the poses, and no silent overwrite."""
from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path

from pydantic import BaseModel

from .config import save_config


class ResultsExistError(FileExistsError):
    pass


def results_folder(out: str | Path | None, parent: str | Path = "results", name: str = "run",
                   overwrite: bool = False) -> Path:
    """The folder a command writes into: ``out`` itself, or a new timestamped folder under ``parent``.

    An existing non-empty ``out`` is refused unless ``overwrite`` is set.
    """
    if out is not None:
        folder = Path(out)
        if folder.exists() and any(folder.iterdir()) and not overwrite:
            raise ResultsExistError(f"{folder} already exists and is not empty; pass --overwrite to replace it")
        folder.mkdir(parents=True, exist_ok=True)
        return folder
    parent = Path(parent)
    stamp = _dt.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    folder = parent / f"{stamp}-{name}"
    k = 1
    while folder.exists():
        folder = parent / f"{stamp}-{name}-{k}"
        k += 1
    folder.mkdir(parents=True)
    latest = parent / "latest"
    try:
        if latest.is_symlink() or latest.exists():
            latest.unlink()
        os.symlink(folder.name, latest)
    except OSError:
        pass
    return folder


def write_run_files(folder: Path, config: BaseModel | None = None, summary: dict | None = None) -> None:
    """Write ``config.yaml`` and ``summary.json`` into a results folder."""
    if config is not None:
        save_config(config, folder / "config.yaml")
    if summary is not None:
        (folder / "summary.json").write_text(json.dumps(summary, indent=2, default=float), encoding="utf-8")
