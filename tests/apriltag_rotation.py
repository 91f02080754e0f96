"""Real photographs of one AprilTag turned on a stand by known angles (tests/data/apriltag_rotation), and the
rotation error of a per-tag pose against that truth.

The truth is the turntable: photo i shows the tag turned by ``angle_deg[i]`` about one fixed axis, from one
camera. The reference pose (the tag at 0 deg in the camera frame) and the axis are not given, so they are fitted
to each method's own poses (robust least squares; a constant change of the tag's frame convention is absorbed by
them too), and each photo's error is the angle between its pose and the turntable's prediction. A pose that took
the wrong one of the two planar solutions is off by tens of degrees and stands out; a method cannot hide its own
errors in the fit (5 parameters for 15 photos).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from sitepose.core.camera import PinholeCamera

FOLDER = Path(__file__).parent / "data" / "apriltag_rotation"
TAG_SIZE_M = 0.065
TAG_ID = 76
# The intrinsics of the rectified 1056x792 frames (test_info.yaml of lib-dt-apriltags), moved by the crop offset.
CROP_X0_PX, CROP_Y0_PX = 400, 200
FX_PX, FY_PX, CX_PX, CY_PX = 329.8729619143081, 332.94611303946357, 528.0, 396.0
WRONG_SOLUTION_DEG = 10.0


def camera() -> PinholeCamera:
    """The crops' camera (OpenCV convention: pixel centres on integers; no distortion, the frames are rectified)."""
    return PinholeCamera(FX_PX, FY_PX, CX_PX - CROP_X0_PX, CY_PX - CROP_Y0_PX, 300, 300)


def photos() -> list[tuple[float, np.ndarray]]:
    """(turn angle in deg, gray uint8 image) for every photo, by angle."""
    out = []
    for path in sorted(FOLDER.glob("rotation_*.png")):
        out.append((float(path.stem.split("_")[1]), cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)))
    return sorted(out, key=lambda p: p[0])


def _predict(params: np.ndarray, angles_rad: np.ndarray) -> Rotation:
    ref = Rotation.from_rotvec(params[:3])
    th, ph = params[3], params[4]
    axis = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    return ref * Rotation.from_rotvec(angles_rad[:, None] * axis[None, :])


def turntable_errors_deg(rotations: np.ndarray, angles_deg: np.ndarray) -> np.ndarray:
    """Per photo, the angle (deg) between the measured rotation (n, 3, 3) and the best-fitting turntable."""
    rots = Rotation.from_matrix(np.asarray(rotations, float))
    a = np.radians(np.asarray(angles_deg, float))
    best = None
    for sign in (1.0, -1.0):
        for axis0 in ((np.pi / 2, np.pi / 2), (np.pi / 2, 0.0), (0.0, 0.0)):   # tag y, x, z to start from
            x0 = np.r_[rots[int(np.argmin(np.abs(a)))].as_rotvec(), axis0]

            def resid(p, s=sign):
                return ((_predict(p, s * a)).inv() * rots).as_rotvec().ravel()

            fit = least_squares(resid, x0, loss="soft_l1", f_scale=np.radians(2.0))
            err = np.degrees(np.linalg.norm(resid(fit.x).reshape(-1, 3), axis=1))
            if best is None or np.median(err) < np.median(best):
                best = err
    return best
