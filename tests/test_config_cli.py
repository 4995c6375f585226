"""Configuration loading/overrides and the command line surface."""
from __future__ import annotations

import subprocess
import sys

import pytest
import yaml
from conftest import REPO

from fgloc.config import ConfigError, PipelineConfig, config_to_yaml, load_config


def test_default_config_file_matches_models():
    """configs/default.yaml names every tunable with the model defaults (regenerate with
    `python tools/write_default_config.py`)."""
    path = REPO / "configs" / "default.yaml"
    assert load_config(path) == PipelineConfig()
    assert path.read_text().endswith(config_to_yaml(PipelineConfig())), "run python tools/write_default_config.py"


def test_override_and_misspelt_key(tmp_path):
    cfg = load_config(overrides=["bev.resolution=0.01", "pf.n_particles=50"])
    assert cfg.bev.resolution == 0.01 and cfg.pf.n_particles == 50
    with pytest.raises(ConfigError, match=r"bev.resolutoin: unknown key \(misspelt\?\)"):
        load_config(overrides=["bev.resolutoin=0.01"])
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"bev": {"resolution": -1}}))
    with pytest.raises(ConfigError, match=r"c.yaml.*bev.resolution: Input should be greater than 0"):
        load_config(p)
    with pytest.raises(ConfigError, match="not of the form section.key=value"):
        load_config(overrides=["bev.resolution"])


def test_config_yaml_round_trip(tmp_path):
    cfg = load_config(overrides=["bev.x_max=9.0"])
    p = tmp_path / "c.yaml"
    p.write_text(config_to_yaml(cfg))
    assert load_config(p) == cfg


def test_help_lists_subcommands():
    out = subprocess.run([sys.executable, "-m", "fgloc", "--help"], capture_output=True, text=True, check=True).stdout
    for name in ("simulate", "odometry", "localize", "smooth", "build-map", "eval", "bench", "calibrate", "demo"):
        assert name in out
