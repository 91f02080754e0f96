"""The marker rig file (YAML; JSON is valid YAML), validated with pydantic.

::

    family: tag36h11
    tag_size_m: 0.1524            # side of the black square
    camera: {fx_px: 1108, fy_px: 1108, cx_px: 639.5, cy_px: 359.5, dist: [k1, k2, p1, p2, k3]}   # optional
                                  # (pnp needs it), or the path of a camera file from `sitepose markers calibrate`
    links:
      boom:   {tags: [0, 1], offset_deg: 0.0}
      stick:  {tags: [2, 3]}
      bucket: {tags: [4, 5]}      # optional (tags on the bucket or its linkage)
    machine: midsize-20t          # optional preset or machine YAML path
    forward: right                # where the machine's forward points in the image: right or left
    reference: {tag: 10, tilt_deg: 0.0}   # optional upright tag on the house: gives the horizontal
    gravity_camera: [0.0, 1.0, 0.0]       # optional gravity direction in the camera frame (x right, y down, z fwd)
    detector: {backend: apriltag, quad_decimate: 0, min_decision_margin: 20, roi_tracking: true,
               full_scan_every_frames: 10}   # optional; backend: apriltag (apriltag-python) or pupil-apriltags
    filter: {kind: kalman, accel_sigma_deg_s2: 30, max_gap_s: 0.5}   # optional; kind: kalman or none

v1 names (``fx``, ``fy``, ``cx``, ``cy``, ``quad_sigma``, ``full_scan_every``, ``reset_after``) are read as their
v2 names (``fx_px``, ..., ``quad_sigma_px``, ``full_scan_every_frames``, ``reset_after_frames``) with one warning.
A camera file (``camera: camera.yaml``, relative to the rig) holds ``camera:`` and, when the ground was measured,
``world_from_camera:``; its gravity direction then serves as ``gravity_camera`` unless the rig gives one.

A link angle is the inclination above the horizontal of the direction from the link's first listed tag to its
second (deg), with ``offset_deg`` added (the kinematic-equivalency offset; when a link gives none, the machine's
``marker_offsets_deg`` is used, else 0).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import MachineGeometry
from sitepose.errors import InputError
from sitepose.io.config import parse_yaml_mapping, validate_config
from sitepose.io.machines import load_machine
from sitepose.markers.detect import MAX_DECIMATE, DetectorConfig

__all__ = ["LINK_NAMES", "Rig", "load_camera_file", "load_rig", "rig_from_dict", "upgrade_v1"]

LINK_NAMES = ("boom", "stick", "bucket")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Camera(_Strict):
    fx_px: float = Field(gt=0, lt=1e6)
    fy_px: float = Field(gt=0, lt=1e6)
    cx_px: float = Field(gt=-1e5, lt=1e5)
    cy_px: float = Field(gt=-1e5, lt=1e5)
    width_px: int = Field(0, ge=0, le=100_000)
    height_px: int = Field(0, ge=0, le=100_000)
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
    tilt_deg: float = Field(0.0, ge=-180.0, le=180.0)


class _Detector(_Strict):
    backend: Literal["apriltag", "pupil"] = "apriltag"
    quad_decimate: float = Field(0.0, ge=0.0, le=MAX_DECIMATE)
    quad_sigma_px: float = Field(0.0, ge=0.0, le=20.0)
    refine_edges: bool = True
    decode_sharpening: float = Field(0.25, ge=0.0, le=10.0)
    nthreads: int = Field(1, ge=1, le=256)
    min_decision_margin: float = Field(20.0, ge=0.0, le=10_000.0)
    max_hamming: int = Field(1, ge=0, le=3)
    roi_tracking: bool = True
    full_scan_every_frames: int = Field(10, ge=1, le=1_000_000)


class _Filter(_Strict):
    kind: Literal["kalman", "none"] = "kalman"
    accel_sigma_deg_s2: float = Field(30.0, gt=0)
    pair_sigma_deg: float = Field(0.15, gt=0)
    single_sigma_deg: float = Field(0.6, gt=0)
    gate_sigma: float = Field(5.0, gt=0)
    gate_min_deg: float = Field(4.0, ge=0)
    max_gap_s: float = Field(0.5, ge=0)
    reset_after_frames: int = Field(3, ge=1)
    # A pair measurement is precise (never overruled by the motion model) when both decodes are at least this
    # strong, the corner lines agree (planar spread) and each tag's pose reprojects (pnp) within these bounds.
    precise_margin: float = Field(40.0, ge=0)
    precise_spread_deg: float = Field(0.5, gt=0)
    precise_reproj_px: float = Field(1.0, gt=0)
    precise_agreement_deg: float = Field(10.0, gt=0)


class RigSpec(_Strict):
    """The rig file as pydantic sees it."""

    family: str = "tag36h11"
    tag_size_m: float = Field(gt=0, le=10.0)
    camera: _Camera | None = None
    camera_file: str | None = None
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
        base = Path(source).parent if source not in ("rig", "") else Path(".")
        cam_spec, self.world_from_camera = spec.camera, None
        if spec.camera_file is not None:
            if cam_spec is not None:
                raise InputError(f"{source}: camera_file: give either camera or camera_file, not both")
            path = Path(spec.camera_file)
            path = path if path.is_absolute() else base / path
            cam_spec, self.world_from_camera = load_camera_file(path)
        self.camera = None if cam_spec is None else PinholeCamera(
            cam_spec.fx_px, cam_spec.fy_px, cam_spec.cx_px, cam_spec.cy_px, cam_spec.width_px,
            cam_spec.height_px, tuple(cam_spec.dist))
        try:
            det = spec.detector.model_dump(exclude={"roi_tracking", "full_scan_every_frames"})
            det["quad_sigma"] = det.pop("quad_sigma_px")
            self.detector = DetectorConfig(family=spec.family, **det)
        except InputError as exc:
            raise InputError(f"{source}: {exc}") from None
        self.machine: MachineGeometry | None = None
        if spec.machine is not None:
            m = spec.machine
            if not Path(m).is_file() and (base / m).is_file():
                m = str(base / m)
            try:
                self.machine = load_machine(m)
            except InputError as exc:
                raise InputError(f"{source}: key 'machine': {exc}") from None
        self.forward_sign = 1.0 if spec.forward == "right" else -1.0
        self.reference_tag = None if spec.reference is None else spec.reference.tag
        self.reference_tilt_rad = 0.0 if spec.reference is None else float(np.radians(spec.reference.tilt_deg))
        g = spec.gravity_camera
        if g is None and self.world_from_camera is not None:
            g = self.world_from_camera[:3, :3].T @ np.array([0.0, 0.0, -1.0])  # world down, in the camera frame
        self.gravity_camera = None if g is None else np.asarray(g, float) / np.linalg.norm(g)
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


V1_NAMES = {"camera": {"fx": "fx_px", "fy": "fy_px", "cx": "cx_px", "cy": "cy_px"},
            "detector": {"quad_sigma": "quad_sigma_px", "full_scan_every": "full_scan_every_frames"},
            "filter": {"reset_after": "reset_after_frames"}}


def upgrade_v1(data: dict, source: str, warn=None) -> dict:
    """The mapping with v1 key names read as their v2 names; one warning line per file that used any."""
    out, old = dict(data), []
    for block, names in V1_NAMES.items():
        sub = out.get(block)
        if isinstance(sub, dict):
            sub = dict(sub)
            for v1, v2 in names.items():
                if v1 in sub and v2 not in sub:
                    sub[v2] = sub.pop(v1)
                    old.append((f"{block}.{v1}", f"{block}.{v2}"))
            out[block] = sub
    if old:
        msg = f"warning: {source}: " + ", ".join(f"'{a}'" for a, _ in old) + " v1 name(s); read as " + ", ".join(
            f"'{b}'" for _, b in old)
        (warn or (lambda m: print(m, file=sys.stderr)))(msg)
    return out


def load_camera_file(path: str | Path) -> tuple[_Camera, np.ndarray | None]:
    """The intrinsics and, when measured, the 4x4 ``world_from_camera`` of a camera file (YAML)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such camera file")
    try:
        data = parse_yaml_mapping(path.read_text(), str(path), "camera")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read camera file: {exc}") from None
    data = upgrade_v1(data, str(path))
    if not isinstance(data.get("camera"), dict):
        raise InputError(f"{path}: camera: missing (a mapping of fx_px, fy_px, cx_px, cy_px, dist)")
    cam = validate_config(_Camera, data["camera"], f"{path}: camera")
    wfc = data.get("world_from_camera")
    if wfc is not None:
        m = np.asarray(wfc.get("matrix") if isinstance(wfc, dict) else None, dtype=float) \
            if isinstance(wfc, dict) and wfc.get("matrix") is not None else None
        if m is None or m.shape != (4, 4) or not np.all(np.isfinite(m)) or \
                not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-5):
            raise InputError(f"{path}: world_from_camera: matrix: must be a 4x4 rigid transform")
        wfc = m
    return cam, wfc


def rig_from_dict(data: dict, source: str = "rig") -> Rig:
    """A rig from a mapping (the parsed YAML); InputError names the source and the offending key."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping of rig keys, got {type(data).__name__}")
    data = upgrade_v1(data, source)
    if isinstance(data.get("camera"), str):  # camera: path/to/camera.yaml
        data = {**{k: v for k, v in data.items() if k != "camera"}, "camera_file": data["camera"]}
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
