"""The marker rig file (YAML; JSON is valid YAML), validated with pydantic.

::

    family: tag36h11
    tag_size_m: 0.1524            # side of the black square
    camera: {fx: 1108, fy: 1108, cx: 639.5, cy: 359.5, dist: [k1, k2, p1, p2, k3]}   # optional; pnp needs it
    links:
      boom:   {tags: [0, 1], offset_deg: 0.0}
      stick:  {tags: [2, 3]}
      bucket: {tags: [4, 5]}      # optional (tags on the bucket or its linkage)
    machine: midsize-20t          # optional preset or machine YAML path
    forward: right                # where the machine's forward points in the image: right or left
    reference: {tag: 10, tilt_deg: 0.0}   # optional upright tag on the house: gives the horizontal
    gravity_camera: [0.0, 1.0, 0.0]       # optional gravity direction in the camera frame (x right, y down, z fwd)
    detector: {backend: apriltag, quad_decimate: 0, min_decision_margin: 20, roi_tracking: true,
               full_scan_every: 10}   # optional; backend: apriltag (apriltag-python) or pupil (pupil-apriltags)
    filter: {kind: kalman, accel_sigma_deg_s2: 30, max_gap_s: 0.5}   # optional

A link angle is the inclination above the horizontal of the direction from the link's first listed tag to its
second (deg), with ``offset_deg`` added (the kinematic-equivalency offset; when a link gives none, the machine's
``marker_offsets_deg`` is used, else 0).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from sitepose.core.camera import PinholeCamera
from sitepose.core.config import parse_yaml_mapping, validate_config
from sitepose.core.kinematics import MachineGeometry
from sitepose.core.machines import load_machine
from sitepose.errors import InputError
from sitepose.markers.detect import DetectorConfig

__all__ = ["LINK_NAMES", "Rig", "load_rig", "rig_from_dict"]

LINK_NAMES = ("boom", "stick", "bucket")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Camera(_Strict):
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    width_px: int = Field(0, ge=0)
    height_px: int = Field(0, ge=0)
    dist: list[float] = []

    @field_validator("dist")
    @classmethod
    def _dist_len(cls, v: list[float]) -> list[float]:
        if len(v) not in (0, 4, 5, 8, 12, 14):
            raise ValueError(f"needs 0, 4, 5, 8, 12 or 14 coefficients, got {len(v)}")
        return v


class _Link(_Strict):
    tags: list[int] = Field(min_length=1, max_length=2)
    offset_deg: float | None = None

    @field_validator("tags")
    @classmethod
    def _distinct(cls, v: list[int]) -> list[int]:
        if len(set(v)) != len(v) or any(t < 0 for t in v):
            raise ValueError(f"tag ids must be distinct and >= 0, got {v}")
        return v


class _Links(_Strict):
    boom: _Link
    stick: _Link | None = None
    bucket: _Link | None = None


class _Reference(_Strict):
    tag: int = Field(ge=0)
    tilt_deg: float = 0.0


class _Detector(_Strict):
    backend: Literal["apriltag", "pupil"] = "apriltag"
    quad_decimate: float = Field(0.0, ge=0.0)
    quad_sigma: float = Field(0.0, ge=0.0)
    refine_edges: bool = True
    decode_sharpening: float = Field(0.25, ge=0.0)
    nthreads: int = Field(1, ge=1)
    min_decision_margin: float = Field(20.0, ge=0.0)
    max_hamming: int = Field(1, ge=0)
    roi_tracking: bool = True
    full_scan_every: int = Field(10, ge=1)


class _Filter(_Strict):
    kind: Literal["kalman", "none"] = "kalman"
    accel_sigma_deg_s2: float = Field(30.0, gt=0)
    pair_sigma_deg: float = Field(0.15, gt=0)
    single_sigma_deg: float = Field(0.6, gt=0)
    gate_sigma: float = Field(5.0, gt=0)
    gate_min_deg: float = Field(4.0, ge=0)
    max_gap_s: float = Field(0.5, ge=0)
    reset_after: int = Field(3, ge=1)


class RigSpec(_Strict):
    """The rig file as pydantic sees it."""

    family: str = "tag36h11"
    tag_size_m: float = Field(gt=0)
    camera: _Camera | None = None
    links: _Links
    machine: str | None = None
    forward: Literal["right", "left"] = "right"
    reference: _Reference | None = None
    gravity_camera: list[float] | None = None
    detector: _Detector = _Detector()
    filter: _Filter = _Filter()

    @field_validator("gravity_camera")
    @classmethod
    def _unit(cls, v):
        if v is not None and (len(v) != 3 or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-6):
            raise ValueError(f"must be 3 finite numbers, not all zero, got {v}")
        return v

    @model_validator(mode="after")
    def _unique_ids(self):
        ids = [t for name in LINK_NAMES if (lk := getattr(self.links, name)) is not None for t in lk.tags]
        if self.reference is not None:
            ids.append(self.reference.tag)
        if len(set(ids)) != len(ids):
            raise ValueError(f"a tag id is used twice across links and reference: {ids}")
        return self


class Rig:
    """A validated rig: detector settings, link tags, camera, machine, gravity or reference tag."""

    def __init__(self, spec: RigSpec, source: str = "rig") -> None:
        self.spec = spec
        self.source = source
        self.tag_size_m = spec.tag_size_m
        self.links: dict[str, tuple[int, ...]] = {
            n: tuple(lk.tags) for n in LINK_NAMES if (lk := getattr(spec.links, n)) is not None}
        self.camera = None if spec.camera is None else PinholeCamera(
            spec.camera.fx, spec.camera.fy, spec.camera.cx, spec.camera.cy, spec.camera.width_px,
            spec.camera.height_px, tuple(spec.camera.dist))
        try:
            self.detector = DetectorConfig(family=spec.family, **spec.detector.model_dump(
                exclude={"roi_tracking", "full_scan_every"}))
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from None
        self.machine: MachineGeometry | None = None
        if spec.machine is not None:
            m = spec.machine
            base = Path(source).parent if source not in ("rig", "") else Path(".")
            if not Path(m).is_file() and (base / m).is_file():
                m = str(base / m)
            try:
                self.machine = load_machine(m)
            except InputError as exc:
                raise InputError(f"{source}: key 'machine': {exc}") from None
        self.forward_sign = 1.0 if spec.forward == "right" else -1.0
        self.reference_tag = None if spec.reference is None else spec.reference.tag
        self.reference_tilt_rad = 0.0 if spec.reference is None else float(np.radians(spec.reference.tilt_deg))
        self.gravity_camera = None if spec.gravity_camera is None else \
            np.asarray(spec.gravity_camera, float) / np.linalg.norm(spec.gravity_camera)
        self.filter = spec.filter

    @property
    def tag_ids(self) -> dict[int, str]:
        """Every tag id of the rig to its link name (``"reference"`` for the reference tag)."""
        out = {t: n for n, ids in self.links.items() for t in ids}
        if self.reference_tag is not None:
            out[self.reference_tag] = "reference"
        return out

    def offset_rad(self, link: str) -> float:
        """The link's kinematic-equivalency offset (rad): the rig's, else the machine's, else 0."""
        lk = getattr(self.spec.links, link)
        if lk is not None and lk.offset_deg is not None:
            return float(np.radians(lk.offset_deg))
        if self.machine is not None:
            return float(getattr(self.machine, f"{link}_marker_offset_rad"))
        return 0.0

    def to_dict(self) -> dict:
        return self.spec.model_dump()


def rig_from_dict(data: dict, source: str = "rig") -> Rig:
    """A rig from a mapping (the parsed YAML); InputError names the source and the offending key."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping of rig keys, got {type(data).__name__}")
    return Rig(validate_config(RigSpec, data, source), source)


def load_rig(path: str | Path) -> Rig:
    """Read and validate a rig YAML/JSON file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such rig file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read rig file: {exc}") from None
    return rig_from_dict(parse_yaml_mapping(text, str(path), "rig"), str(path))
