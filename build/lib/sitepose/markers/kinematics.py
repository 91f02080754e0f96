"""Link inclinations to pin positions through the shared excavator model, and the touch-the-ground calibration.

Markers measure absolute inclinations; :func:`sitepose.core.kinematics.relative_from_absolute` turns them into
joint angles and :func:`~sitepose.core.kinematics.forward_kinematics` gives the pins in the machine frame (swing 0:
the arm plane is the x-z plane). Without bucket tags the lowest tracked point is the stick-bucket pin.

Touch-the-ground: with the bucket resting on a surface of known height, the machine's base height follows from
the tracked point's height in the machine frame; afterwards every frame reports the point's depth below that
surface.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitepose.core.kinematics import KEYPOINT_NAMES, MachineGeometry, forward_kinematics, relative_from_absolute
from sitepose.errors import CalibrationError, InputError
from sitepose.io.results import write_json_atomic

__all__ = ["GroundCalibration", "calibrate_ground", "load_ground", "pins_from_inclinations"]


def pins_from_inclinations(geometry: MachineGeometry, boom_rad: float, stick_rad: float,
                           bucket_rad: float | None = None) -> tuple[dict, str]:
    """Pin positions (m, machine frame) from absolute pin-line inclinations; and the name of the tip point.

    Returns ``({keypoint: [x, y, z]}, tip)`` where ``tip`` is ``bucket_tip`` when the bucket is measured, else
    ``stick_bucket`` (and ``bucket_tip`` is left out).
    """
    incl = np.array([boom_rad, stick_rad, stick_rad if bucket_rad is None else bucket_rad], float)
    if not np.all(np.isfinite(incl)):
        raise InputError(f"pins_from_inclinations: inclinations must be finite, got {incl.tolist()}")
    q = np.concatenate([[0.0], relative_from_absolute(incl)])
    pts = forward_kinematics(geometry, q)
    names = KEYPOINT_NAMES if bucket_rad is not None else KEYPOINT_NAMES[:3]
    return {n: pts[i].tolist() for i, n in enumerate(names)}, names[-1]


@dataclass(frozen=True)
class GroundCalibration:
    """Base height of the machine frame above the site datum, fixed by touching a surface of known height.

    ``base_height_m``: height of the machine-frame origin (ground under the swing axis) above the datum;
    ``surface_height_m``: the reference surface's height above the datum; ``point``: the tracked point that
    touched it; ``frames``: the frames used; ``spread_m``: std of the point's height over those frames.
    """

    base_height_m: float
    surface_height_m: float = 0.0
    point: str = "bucket_tip"
    frames: tuple[int, ...] = ()
    spread_m: float = 0.0

    def depth_below_m(self, point_z_machine_m: float) -> float:
        """Depth (m, positive below) of a point under the reference surface."""
        return float(self.surface_height_m - (point_z_machine_m + self.base_height_m))

    def to_dict(self) -> dict:
        return {"base_height_m": self.base_height_m, "surface_height_m": self.surface_height_m,
                "point": self.point, "frames": list(self.frames), "spread_m": self.spread_m}

    def save(self, path: str | Path) -> Path:
        return write_json_atomic(path, self.to_dict())


def calibrate_ground(point_z_machine_m, surface_height_m: float = 0.0, point: str = "bucket_tip",
                     frames=()) -> GroundCalibration:
    """Calibration from the touching point's heights (m, machine frame) over one or more frames (median)."""
    z = np.asarray([v for v in np.ravel(point_z_machine_m) if v is not None], float)
    z = z[np.isfinite(z)]
    if z.size == 0:
        raise CalibrationError("calibrate_ground: the touching point was not measured in any calibration frame")
    zm = float(np.median(z))
    return GroundCalibration(float(surface_height_m - zm), float(surface_height_m), point,
                             tuple(int(f) for f in frames), float(np.std(z)))


def load_ground(path: str | Path) -> GroundCalibration:
    """Read a calibration written by ``sitepose markers calibrate-ground``."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
        return GroundCalibration(float(d["base_height_m"]), float(d.get("surface_height_m", 0.0)),
                                 str(d.get("point", "bucket_tip")), tuple(d.get("frames", ())),
                                 float(d.get("spread_m", 0.0)))
    except FileNotFoundError:
        raise InputError(f"{path}: no such ground calibration file") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a ground calibration (needs base_height_m): {exc}") from None
