"""Camera intrinsics from views of a printed ChArUco board, and the camera's pose over the ground from one view.

OpenCV's ChArUco detector (``cv2.aruco.CharucoDetector``) finds the board's chessboard corners with their ids;
``cv2.calibrateCamera`` fits the pinhole and its distortion (k1, k2, p1, p2, k3). Per view and overall RMS
reprojection errors are reported; a run is refused, with the reason, when fewer than ``MIN_VIEWS`` views show at
least ``MIN_CORNERS`` corners, or when the views are too alike to fix the focal length (the boards' normals all
within ``MIN_TILT_SPREAD_DEG`` of each other).

Board frame (OpenCV's): x along the board's squares to the right of the printed image, y down it, z into the
board. Ground frame (``world``): the board laid flat face up, x along the board's x, y along its -y, z up.
``world_from_camera`` maps camera-frame points (x right, y down, z forward) into it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from sitepose.core.camera import PinholeCamera
from sitepose.errors import CalibrationError, InputError

__all__ = ["MIN_CORNERS", "MIN_TILT_SPREAD_DEG", "MIN_VIEWS", "BoardSpec", "Calibration", "GroundPose",
           "board_image", "calibrate_views", "detect_board", "ground_pose", "parse_board"]

MIN_VIEWS = 6
MIN_CORNERS = 8
MIN_TILT_SPREAD_DEG = 15.0
_DICTS = {name[5:].lower(): getattr(cv2.aruco, name) for name in dir(cv2.aruco) if name.startswith("DICT_")}


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: ``squares_x`` by ``squares_y`` squares of ``square_m``, markers of ``marker_m``."""

    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "5x5_100"

    def __post_init__(self) -> None:
        if not (2 <= self.squares_x <= 64 and 2 <= self.squares_y <= 64):
            raise InputError(f"board: squares: each side must be 2 to 64 squares, got {self.squares_x}x"
                             f"{self.squares_y}")
        if not (0.001 <= self.square_m <= 2.0):
            raise InputError(f"board: square_m: must be in [0.001, 2] m, got {self.square_m}")
        if not (0 < self.marker_m < self.square_m):
            raise InputError(f"board: marker_m: must be > 0 and smaller than the square ({self.square_m} m), "
                             f"got {self.marker_m}")
        if self.dictionary not in _DICTS:
            raise InputError(f"board: dictionary: unknown {self.dictionary!r} (e.g. 5x5_100, 4x4_50, "
                             f"apriltag_36h11)")
        n_markers = (self.squares_x * self.squares_y) // 2
        size = int(self.dictionary.split("_")[-1]) if self.dictionary.split("_")[-1].isdigit() else 10**6
        if "apriltag" not in self.dictionary and n_markers > size:
            raise InputError(f"board: dictionary: {self.dictionary} has {size} markers, the board needs {n_markers}")

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def board(self):
        d = cv2.aruco.getPredefinedDictionary(_DICTS[self.dictionary])
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)

    def to_dict(self) -> dict:
        return {"squares_x": self.squares_x, "squares_y": self.squares_y, "square_m": self.square_m,
                "marker_m": self.marker_m, "dictionary": self.dictionary}

    def text(self) -> str:
        return f"{self.squares_x}x{self.squares_y}:{self.square_m:g}:{self.marker_m:g}:{self.dictionary}"


def parse_board(text: str) -> BoardSpec:
    """``COLSxROWS:SQUARE_M:MARKER_M[:DICT]`` (e.g. ``7x5:0.04:0.03:5x5_100``) or a board YAML file's path."""
    path = Path(text)
    if path.suffix in (".yaml", ".yml", ".json") or path.is_file():
        if not path.is_file():
            raise InputError(f"{path}: no such board file")
        import yaml

        try:
            data = yaml.safe_load(path.read_text())
            data = data.get("board", data)
            return BoardSpec(int(data["squares_x"]), int(data["squares_y"]), float(data["square_m"]),
                             float(data["marker_m"]), str(data.get("dictionary", "5x5_100")))
        except (yaml.YAMLError, OSError, KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"{path}: board: not a board file ({exc})") from None
    parts = text.split(":")
    try:
        sx, sy = (int(v) for v in parts[0].lower().split("x"))
        square, marker = float(parts[1]), float(parts[2])
    except (ValueError, IndexError):
        raise InputError(f"--board: expected COLSxROWS:SQUARE_M:MARKER_M[:DICT] (e.g. 7x5:0.04:0.03), got "
                         f"{text!r}") from None
    if len(parts) > 4:
        raise InputError(f"--board: too many fields in {text!r}")
    return BoardSpec(sx, sy, square, marker, parts[3].lower() if len(parts) == 4 else "5x5_100")


def board_image(spec: BoardSpec, dpi: float = 300.0, margin_m: float = 0.01) -> np.ndarray:
    """The board as a gray image at ``dpi`` (print it at 100 %), with a white margin of ``margin_m``."""
    if not (50 <= dpi <= 2400):
        raise InputError(f"--dpi: must be in [50, 2400], got {dpi}")
    px_m = dpi / 0.0254
    w, h = (round(v * px_m) for v in spec.size_m)
    if max(w, h) > 30000:
        raise InputError(f"board: {w}x{h} px at {dpi:g} dpi is too large; lower --dpi")
    img = spec.board().generateImage((w, h), marginSize=0, borderBits=1)
    m = round(margin_m * px_m)
    return np.pad(img, m, constant_values=255)


def detect_board(gray: np.ndarray, spec: BoardSpec, detector=None) -> tuple[np.ndarray, np.ndarray]:
    """The board's chessboard corners in one view: object points (N, 3) m and image points (N, 2) px."""
    board = spec.board()
    det = detector or cv2.aruco.CharucoDetector(board)
    corners, ids, _, _ = det.detectBoard(gray)
    if ids is None or len(ids) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    obj = board.getChessboardCorners()[ids.ravel()]
    return obj.astype(np.float64), corners.reshape(-1, 2).astype(np.float64)


@dataclass
class Calibration:
    """The fitted camera, overall and per-view RMS reprojection (px), the views used and those left out."""

    camera: PinholeCamera
    rms_px: float
    per_view_rms_px: list
    views: list
    skipped: dict = field(default_factory=dict)
    tilt_spread_deg: float = 0.0
    board: BoardSpec | None = None

    def to_dict(self) -> dict:
        c = self.camera
        return {"camera": {"fx_px": c.fx, "fy_px": c.fy, "cx_px": c.cx, "cy_px": c.cy, "width_px": c.width_px,
                           "height_px": c.height_px, "dist": list(c.dist)},
                "calibration": {"rms_px": self.rms_px, "views_used": len(self.views),
                                "per_view_rms_px": dict(zip(self.views, self.per_view_rms_px, strict=True)),
                                "skipped": self.skipped, "tilt_spread_deg": self.tilt_spread_deg,
                                "board": None if self.board is None else self.board.to_dict(),
                                "method": "OpenCV ChArUco + calibrateCamera (k1 k2 p1 p2 k3)"}}


def calibrate_views(views, spec: BoardSpec, image_size: tuple[int, int] | None = None) -> Calibration:
    """Calibrate from ``views``: an iterable of (name, gray or BGR image). Refuses (CalibrationError) with a reason.

    ``image_size`` (width, height) defaults to the first view's; every view must have that size.
    """
    board = spec.board()
    det = cv2.aruco.CharucoDetector(board)
    obj_pts, img_pts, names, skipped = [], [], [], {}
    size = image_size
    for name, image in views:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        if (gray.shape[1], gray.shape[0]) != tuple(size):
            skipped[name] = f"size {gray.shape[1]}x{gray.shape[0]} differs from {size[0]}x{size[1]}"
            continue
        obj, img = detect_board(gray, spec, det)
        if len(obj) < MIN_CORNERS:
            skipped[name] = f"{len(obj)} board corners found, need {MIN_CORNERS}"
            continue
        obj_pts.append(obj.astype(np.float32))
        img_pts.append(img.astype(np.float32).reshape(-1, 1, 2))
        names.append(name)
    if len(names) < MIN_VIEWS:
        raise CalibrationError(f"calibrate: only {len(names)} view(s) show the board with at least {MIN_CORNERS} "
                               f"corners; need {MIN_VIEWS} (tilt the board a different way in each)")
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj_pts, img_pts, tuple(size), None, None)
    normals = np.array([cv2.Rodrigues(r)[0][:, 2] for r in rvecs])
    mean = normals.mean(0) / np.linalg.norm(normals.mean(0))
    spread = float(np.degrees(np.arccos(np.clip(normals @ mean, -1, 1))).max() * 2)
    if spread < MIN_TILT_SPREAD_DEG:
        raise CalibrationError(f"calibrate: the {len(names)} views are too alike: the board's normals lie within "
                               f"{spread:.1f} deg of each other (need {MIN_TILT_SPREAD_DEG:g}); tilt the board "
                               f"left, right, up and down by 20-40 deg")
    per_view = []
    for o, i, r, t in zip(obj_pts, img_pts, rvecs, tvecs, strict=True):
        proj = cv2.projectPoints(o, r, t, K, dist)[0].reshape(-1, 2)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - i.reshape(-1, 2)) ** 2, axis=1)))))
    cam = PinholeCamera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(size[0]), int(size[1]),
                        tuple(float(v) for v in np.ravel(dist)[:5]))
    return Calibration(cam, float(rms), per_view, names, skipped, spread, spec)


@dataclass(frozen=True)
class GroundPose:
    """The camera over the ground: ``world_from_camera`` (4, 4), height (m), pitch and roll (deg), RMS (px)."""

    world_from_camera: np.ndarray
    height_m: float
    pitch_deg: float
    roll_deg: float
    rms_px: float
    corners: int

    def to_dict(self) -> dict:
        return {"matrix": np.round(self.world_from_camera, 9).tolist(), "height_m": self.height_m,
                "pitch_deg": self.pitch_deg, "roll_deg": self.roll_deg, "rms_px": self.rms_px,
                "corners": self.corners,
                "convention": "world: ground plane z = 0, z up (the board laid flat, face up); camera: x right, "
                              "y down, z forward; pitch: optical axis below the horizontal; roll: image right "
                              "side below the horizontal"}


def ground_pose(image: np.ndarray, camera: PinholeCamera, spec: BoardSpec, board_thickness_m: float = 0.0
                ) -> GroundPose:
    """The camera's pose over the ground from one view of the board lying flat on it."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    obj, img = detect_board(gray, spec)
    if len(obj) < MIN_CORNERS:
        raise CalibrationError(f"ground pose: {len(obj)} board corners found, need {MIN_CORNERS}")
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist_array, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("ground pose: OpenCV found no pose of the board")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist_array, rvec, tvec)
    proj = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist_array)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))
    cam_from_board = np.eye(4)
    cam_from_board[:3, :3] = cv2.Rodrigues(rvec)[0]
    cam_from_board[:3, 3] = tvec.ravel()
    board_from_world = np.diag([1.0, -1.0, -1.0, 1.0])
    board_from_world[2, 3] = -board_thickness_m  # the board's face lies that much above the ground
    world_from_camera = np.linalg.inv(cam_from_board @ board_from_world)
    r = world_from_camera[:3, :3]
    # Pitch: the optical axis below the horizontal; roll: about the optical axis, image right side down positive.
    pitch = float(np.degrees(np.arcsin(np.clip(-r[2, 2], -1, 1))))
    roll = float(np.degrees(np.arctan2(-r[2, 0], -r[2, 1])))
    return GroundPose(world_from_camera, float(world_from_camera[2, 3]), pitch, roll, rms, len(obj))
