"""Machine presets and the machine-YAML format, read safely and validated with pydantic.

A machine YAML (degrees and metres)::

    name: midsize-20t
    boom_m: 5.6
    stick_m: 2.7
    bucket_m: 1.45
    boom_foot: {x_m: 0.15, z_m: 1.95}
    marker_offsets_deg: {boom: 0.0, stick: 0.0, bucket: 0.0}
    limits_deg: {swing: [-180, 180], boom: [-45, 65], stick: [-155, -25], bucket: [-175, 35]}
    body: {track_length_m: 4.45, ...}      # optional, for renderers and scanners
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from sitepose.core.body import MachineBody
from sitepose.core.kinematics import JointLimits, MachineGeometry
from sitepose.errors import InputError
from sitepose.io.config import load_yaml_file, parse_yaml_mapping, validate_config

__all__ = ["MachineSpec", "load_machine", "machine_from_spec", "preset_names"]

_PRESET_DIR = "machines"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class _BoomFoot(_Strict):
    x_m: float = Field(0.0, gt=-50, lt=50)
    z_m: float = Field(0.0, ge=0, lt=50)


class _Offsets(_Strict):
    boom: float = Field(0.0, ge=-180, le=180)
    stick: float = Field(0.0, ge=-180, le=180)
    bucket: float = Field(0.0, ge=-180, le=180)


def _range(v: list[float]) -> list[float]:
    if len(v) != 2 or v[0] > v[1] or not all(-360 <= x <= 360 for x in v):
        raise ValueError(f"must be [lower, upper] with -360 <= lower <= upper <= 360, got {v}")
    return v


class _Limits(_Strict):
    swing: list[float] = [-180.0, 180.0]
    boom: list[float] = [-60.0, 75.0]
    stick: list[float] = [-160.0, -20.0]
    bucket: list[float] = [-180.0, 40.0]

    _check = field_validator("swing", "boom", "stick", "bucket")(_range)


class _Body(_Strict):
    """The body block; its defaults are :class:`MachineBody`'s, held there alone."""

    track_length_m: float = Field(MachineBody.track_length_m, gt=0, lt=100)
    track_width_m: float = Field(MachineBody.track_width_m, gt=0, lt=100)
    track_height_m: float = Field(MachineBody.track_height_m, gt=0, lt=100)
    house_length_m: float = Field(MachineBody.house_length_m, gt=0, lt=100)
    house_width_m: float = Field(MachineBody.house_width_m, gt=0, lt=100)
    house_height_m: float = Field(MachineBody.house_height_m, gt=0, lt=100)
    cab_height_m: float = Field(MachineBody.cab_height_m, ge=0, lt=100)
    link_width_m: float = Field(MachineBody.link_width_m, gt=0, lt=100)
    bucket_width_m: float = Field(MachineBody.bucket_width_m, gt=0, lt=100)


class MachineSpec(_Strict):
    """The machine YAML as pydantic sees it."""

    name: str = Field(min_length=1, max_length=200)
    boom_m: float = Field(gt=0, lt=100)
    stick_m: float = Field(gt=0, lt=100)
    bucket_m: float = Field(gt=0, lt=50)
    boom_foot: _BoomFoot = _BoomFoot()
    marker_offsets_deg: _Offsets = _Offsets()
    limits_deg: _Limits = _Limits()
    body: _Body = _Body()
    description: str = Field("", max_length=10_000)


def machine_from_spec(spec: MachineSpec) -> MachineGeometry:
    """Geometry (radians inside) from a validated spec."""
    lim = spec.limits_deg
    lo = np.radians([lim.swing[0], lim.boom[0], lim.stick[0], lim.bucket[0]])
    hi = np.radians([lim.swing[1], lim.boom[1], lim.stick[1], lim.bucket[1]])
    off = np.radians([spec.marker_offsets_deg.boom, spec.marker_offsets_deg.stick, spec.marker_offsets_deg.bucket])
    return MachineGeometry(
        name=spec.name,
        boom_m=spec.boom_m,
        stick_m=spec.stick_m,
        bucket_m=spec.bucket_m,
        boom_foot_x_m=spec.boom_foot.x_m,
        boom_foot_z_m=spec.boom_foot.z_m,
        boom_marker_offset_rad=float(off[0]),
        stick_marker_offset_rad=float(off[1]),
        bucket_marker_offset_rad=float(off[2]),
        limits=JointLimits((float(lo[0]), float(lo[1]), float(lo[2]), float(lo[3])),
                           (float(hi[0]), float(hi[1]), float(hi[2]), float(hi[3]))),
        body=MachineBody(**spec.body.model_dump()),
    )


def preset_names() -> list[str]:
    """Names of the built-in machine presets."""
    root = resources.files("sitepose.core") / _PRESET_DIR
    return sorted(p.name[: -len(".yaml")] for p in root.iterdir() if p.name.endswith(".yaml"))


def load_machine(name_or_path: str | Path) -> MachineGeometry:
    """A preset by name (see :func:`preset_names`) or a machine YAML file; InputError names the file and key."""
    source = str(name_or_path)
    if source in preset_names():
        text = (resources.files("sitepose.core") / _PRESET_DIR / f"{name_or_path}.yaml").read_text()
        data = parse_yaml_mapping(text, source, "machine")
    else:
        path = Path(name_or_path)
        if not path.exists():
            raise InputError(f"{source}: no such machine file or preset (presets: {', '.join(preset_names())})")
        data = load_yaml_file(path, "machine")
    return machine_from_spec(validate_config(MachineSpec, data, source))
