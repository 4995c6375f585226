"""Pipeline configuration: one pydantic model per stage inside :class:`PipelineConfig`.

Loaded from YAML (``configs/default.yaml`` holds every tunable with its documentation), overridden on
the command line with ``--set section.key=value`` and written beside every result. A misspelt key is
an error, never ignored. Defaults live here, documented where they are declared.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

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
    """Lane-paint mask: blur + HSV thresholds on the BEV."""

    preset: Literal["white", "duckietown", "gray", "custom"] = Field(
        "white", description="threshold preset: white paint on asphalt, Duckietown tape, brightness only, or custom")


class OdometryConfig(Section):
    """Visual odometry between consecutive BEV frames."""

    frontend: str = Field("orb", description="feature front end")


class ParticleConfig(Section):
    """Particle-filter measurement front end."""

    n_particles: int = Field(200, gt=0, description="particles while tracking")


class BackendConfig(Section):
    """Fusion back end."""

    kind: Literal["isam2", "kalman", "odometry"] = Field("isam2", description="fusion back end")


class OutputConfig(Section):
    """Results folders and logging."""

    results_dir: str = Field("results", description="parent folder of timestamped results folders")


class PipelineConfig(Section):
    bev: BevConfig = BevConfig()
    lanes: LaneConfig = LaneConfig()
    odometry: OdometryConfig = OdometryConfig()
    pf: ParticleConfig = ParticleConfig()
    backend: BackendConfig = BackendConfig()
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
