"""The site file (YAML): the sources a view runs or tails, where marker-tracked machines stand, the safety
thresholds and the marked utilities. Validated with pydantic; a bad key is one line naming the file and key.

Example::

    thresholds: {clearance_m: 3.0, danger_m: 1.0, swing_margin_m: 0.5, dig_depth_m: 2.0, grade_z_m: 0.0,
                 utility_clearance_m: 1.0, join_tolerance_s: 0.25}
    machines:                       # only for marker streams, which measure angles but not where the machine is
      - {id: ex1, machine: midsize-20t, base_m: [0, 0, 0], heading_deg: 0, swing_deg: 0}
    utilities:
      - {name: gas main, line_m: [[5, -10, -1.2], [5, 10, -1.2]], radius_m: 0.15}
      - {name: vault, box_min_m: [8, 2, -2], box_max_m: [9, 3, 0]}
    sources:
      - {name: arm, kind: markers, out: out/track.jsonl, command: [sitepose, markers, track, cam.mp4, ...]}
      - {name: scan, kind: lidar, out: out/scan.jsonl, points: out/ply}
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from sitepose.errors import InputError
from sitepose.io.config import parse_yaml_mapping, validate_config

__all__ = ["KINDS", "MachinePlacement", "SiteFile", "Source", "Thresholds", "Utility", "load_site"]

KINDS = ("markers", "lidar", "keypoints", "workers", "alerts")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _vec3(v: list[float]) -> list[float]:
    if len(v) != 3:
        raise ValueError(f"expected [x, y, z], got {len(v)} values")
    return v


class Thresholds(_Strict):
    """Alert thresholds (m, s). ``clearance_m`` warns, ``danger_m`` is the danger band inside it."""

    clearance_m: float = Field(3.0, gt=0, lt=100)
    danger_m: float = Field(1.0, ge=0, lt=100)
    swing_margin_m: float = Field(0.5, ge=0, lt=50)
    dig_depth_m: float | None = Field(None, gt=0, lt=100)
    grade_z_m: float = Field(0.0, gt=-1000, lt=1000)
    utility_clearance_m: float = Field(1.0, gt=0, lt=100)
    join_tolerance_s: float = Field(0.25, gt=0, lt=60)

    @model_validator(mode="after")
    def _bands(self) -> Thresholds:
        if self.danger_m > self.clearance_m:
            raise ValueError(f"danger_m ({self.danger_m}) must not exceed clearance_m ({self.clearance_m})")
        return self


class MachinePlacement(_Strict):
    """Where a marker-tracked machine stands (world frame): its swing axis at ground level and track heading."""

    id: str = "machine"
    machine: str = "midsize-20t"
    base_m: list[float] = [0.0, 0.0, 0.0]
    heading_deg: float = Field(0.0, ge=-360, le=360)
    swing_deg: float = Field(0.0, ge=-360, le=360)
    swing_radius_m: float | None = Field(None, gt=0, lt=100)

    _v = field_validator("base_m")(_vec3)


class Utility(_Strict):
    """A marked utility: a line (polyline of points with a radius) or an axis-aligned box, world frame, m."""

    name: str
    line_m: list[list[float]] | None = None
    radius_m: float = Field(0.0, ge=0, lt=10)
    box_min_m: list[float] | None = None
    box_max_m: list[float] | None = None
    clearance_m: float | None = Field(None, gt=0, lt=100)

    @field_validator("line_m")
    @classmethod
    def _line(cls, v):
        if v is not None:
            if len(v) < 2:
                raise ValueError("a line needs at least two points")
            for p in v:
                _vec3(p)
        return v

    @model_validator(mode="after")
    def _one_shape(self) -> Utility:
        box = self.box_min_m is not None or self.box_max_m is not None
        if (self.line_m is not None) == box:
            raise ValueError(f"utility {self.name!r}: give either line_m or box_min_m and box_max_m")
        if box:
            if self.box_min_m is None or self.box_max_m is None:
                raise ValueError(f"utility {self.name!r}: a box needs box_min_m and box_max_m")
            _vec3(self.box_min_m)
            _vec3(self.box_max_m)
            if any(a >= b for a, b in zip(self.box_min_m, self.box_max_m)):
                raise ValueError(f"utility {self.name!r}: box_min_m must be below box_max_m on every axis")
        return self


class Source(_Strict):
    """A stream the view tails: its output file, optionally the command that writes it, and a points folder."""

    name: str = Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_.-]+$")
    kind: Literal["markers", "lidar", "keypoints", "workers", "alerts"] | None = None
    out: str
    command: list[str] | None = None
    points: str | None = None
    frames: str | None = None
    machine: str | None = None
    cwd: str | None = None  # where the command runs; default: the site file's folder


class SiteFile(_Strict):
    """A whole site file; relative paths are resolved against the file's folder by :func:`load_site`."""

    thresholds: Thresholds = Thresholds()
    machines: list[MachinePlacement] = []
    utilities: list[Utility] = []
    sources: list[Source] = []

    @model_validator(mode="after")
    def _unique(self) -> SiteFile:
        names = [s.name for s in self.sources]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"source names must be unique, repeated: {sorted(dup)}")
        return self


def load_site(path: str | Path | None) -> SiteFile:
    """Read and validate a site file; ``None`` gives the defaults. Relative paths become relative to its folder."""
    if path is None:
        return SiteFile()
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such site file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read site file: {exc}") from None
    site = validate_config(SiteFile, parse_yaml_mapping(text, str(path), "site"), str(path))
    root = path.resolve().parent

    def rel(p: str | None) -> str | None:
        return None if p is None else str(p if Path(p).is_absolute() else root / p)

    sources = [s.model_copy(update={"out": rel(s.out), "points": rel(s.points), "frames": rel(s.frames),
                                    "cwd": rel(s.cwd) if s.cwd else str(root)})
               for s in site.sources]
    return site.model_copy(update={"sources": sources})
