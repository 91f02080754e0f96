"""Camera calibration on rendered views of the board with known intrinsics and distortion, refusals, the board
image, the ground pose and the CLI.

The renderer is this file's own (independent of OpenCV's calibration): for every output pixel it removes the known
distortion by fixed-point iteration (written here), casts the ray onto the board's plane and samples the board's
printed image there (pre-blurred to the pixel's footprint).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.errors import CalibrationError, InputError
from sitepose.markers.calibrate import BoardSpec, board_image, calibrate_views, ground_pose, parse_board
from sitepose.markers.rig import rig_from_dict

runner = CliRunner()
W, H = 1280, 720
K_TRUE = np.array([[1010.0, 0, 648.0], [0, 1004.0, 352.0], [0, 0, 1]])
DIST_TRUE = np.array([-0.14, 0.06, 0.0012, -0.0009, 0.0])
SPEC = BoardSpec(9, 6, 0.04, 0.03, "5x5_100")
TEX_PX_M = 8000.0  # texture resolution: 8 px a mm


def _texture():
    w, h = (round(v * TEX_PX_M) for v in SPEC.size_m)
    img = SPEC.board().generateImage((w, h), marginSize=0, borderBits=1).astype(np.float32)
    return cv2.GaussianBlur(img, (0, 0), 6.0)  # about a third of a camera pixel's footprint at these distances


TEX = _texture()


def _undistort(xd, yd, dist):
    """Normalised distorted coordinates to undistorted ones, by fixed-point iteration of OpenCV's model."""
    k1, k2, p1, p2, k3 = dist
    x, y = xd.copy(), yd.copy()
    for _ in range(20):
        r2 = x * x + y * y
        rad = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / rad, (yd - dy) / rad
    return x, y


def _rays(k=K_TRUE, dist=DIST_TRUE):
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    x, y = _undistort((u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], dist)
    return np.stack([x, y, np.ones_like(x)], -1)


RAYS = _rays()  # every pixel's ray through the true camera (the same for every view)


def render_view(rvec, tvec, seed=0):
    """The board seen by the true camera at board-to-camera pose (rvec, tvec); white paper on a grey desk."""
    rot = cv2.Rodrigues(np.asarray(rvec, float))[0]
    t = np.asarray(tvec, float)
    rays = RAYS
    n = rot[:, 2]  # the board plane: n . (p - t) = 0
    s = (n @ t) / (rays @ n)
    p = rays * s[..., None] - t
    bx, by = p @ rot[:, 0], p @ rot[:, 1]
    mx = (bx * TEX_PX_M - 0.5).astype(np.float32)
    my = (by * TEX_PX_M - 0.5).astype(np.float32)
    img = cv2.remap(TEX, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=255.0)
    img = 30 + img * (200 / 255.0)
    img[s <= 0] = 90
    rng = np.random.default_rng(seed)
    img += rng.normal(0, 1.5, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _poses(n, seed=0):
    rng = np.random.default_rng(seed)
    cx, cy = (v / 2 for v in SPEC.size_m)
    out = []
    for i in range(n):
        ax, ay = np.radians(rng.uniform(20, 40) * (1 if i % 2 else -1)), np.radians(rng.uniform(-35, 35))
        rot = cv2.Rodrigues(np.array([ax, 0, 0]))[0] @ cv2.Rodrigues(np.array([0, ay, 0]))[0]
        rot = rot @ cv2.Rodrigues(np.array([0, 0, np.radians(rng.uniform(-20, 20))]))[0]
        centre = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.05, 0.05), rng.uniform(0.42, 0.6)])
        t = centre - rot @ np.array([cx, cy, 0.0])
        out.append((cv2.Rodrigues(rot)[0].ravel(), t))
    return out


@pytest.fixture(scope="module")
def views():
    return [(f"view{i}", render_view(r, t, seed=i)) for i, (r, t) in enumerate(_poses(12))]


def test_calibration_meets_the_bars(views):
    cal = calibrate_views(views, SPEC)
    c = cal.camera
    assert c.fx == pytest.approx(K_TRUE[0, 0], rel=0.005) and c.fy == pytest.approx(K_TRUE[1, 1], rel=0.005)
    assert abs(c.cx - K_TRUE[0, 2]) < 2.0 and abs(c.cy - K_TRUE[1, 2]) < 2.0
    assert cal.rms_px < 0.1 and max(cal.per_view_rms_px) < 0.15 and len(cal.views) == 12
    # The distortion itself: how far each camera's distortion moves the pixels of a grid reaching the image's
    # corners (beyond most views' coverage), the same to within 0.2 px.
    g = np.stack(np.meshgrid(np.linspace(40, W - 40, 15), np.linspace(30, H - 30, 9)), -1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(g, K_TRUE, DIST_TRUE)
    true = cv2.projectPoints(np.concatenate([und, np.ones((len(und), 1, 1))], -1), np.zeros(3), np.zeros(3), c.K,
                             np.asarray(c.dist))[0]
    ideal = cv2.projectPoints(np.concatenate([und, np.ones((len(und), 1, 1))], -1), np.zeros(3), np.zeros(3), c.K,
                              np.zeros(5))[0]
    true_disp = g - cv2.projectPoints(np.concatenate([und, np.ones((len(und), 1, 1))], -1), np.zeros(3), np.zeros(3),
                                      K_TRUE, np.zeros(5))[0]
    assert np.abs((true - ideal) - true_disp).max() < 0.2
    assert cal.to_dict()["camera"]["dist"][0] == pytest.approx(DIST_TRUE[0], abs=0.01)


def test_refusals(views):
    with pytest.raises(CalibrationError, match="only 4 view"):
        calibrate_views(views[:4], SPEC)
    same = [(f"s{i}", render_view(*_poses(1, 5)[0], seed=i)) for i in range(6)]
    with pytest.raises(CalibrationError, match="too alike"):
        calibrate_views(same, SPEC)
    blank = [(f"b{i}", np.full((H, W), 128, np.uint8)) for i in range(8)]
    with pytest.raises(CalibrationError, match="only 0 view"):
        calibrate_views(blank, SPEC)


def test_board_spec_and_image(tmp_path):
    assert parse_board("7x5:0.04:0.03") == BoardSpec()
    assert parse_board("9x6:0.04:0.03:5x5_100") == SPEC
    for bad, match in (("7x5", "COLSxROWS"), ("7x5:0.04:0.05", "marker_m"), ("1x5:0.04:0.03", "squares"),
                       ("7x5:0.04:0.03:nope", "dictionary"), (str(tmp_path / "no.yaml"), "no such board")):
        with pytest.raises(InputError, match=match):
            parse_board(bad)
    img = board_image(BoardSpec(), dpi=254.0, margin_m=0.01)  # 10 px a mm
    assert img.shape == (2000 + 200, 2800 + 200)  # 200 x 280 mm and a 10 mm margin
    with pytest.raises(InputError, match="dpi"):
        board_image(BoardSpec(), dpi=10)


def test_ground_pose_height_pitch_roll():
    # A camera 0.6 m up, pitched 35 deg down at the board's centre, rolled 3 deg; the board lies flat on the ground.
    pitch, roll, height = np.radians(35.0), np.radians(3.0), 0.6
    # world_from_camera rotation: columns are the camera axes in the world (z up).
    z_c = np.array([0.0, np.cos(pitch), -np.sin(pitch)])
    x0 = np.array([1.0, 0.0, 0.0])
    y0 = np.cross(z_c, x0)
    x_c = np.cos(roll) * x0 + np.sin(roll) * y0
    y_c = np.cross(z_c, x_c)
    r_wc = np.column_stack([x_c, y_c, z_c])
    cam_w = np.array([0.18, -0.12 - height / np.tan(pitch), height])
    board_from_world = np.diag([1.0, -1.0, -1.0])
    r_cb = r_wc.T @ board_from_world.T  # board to camera
    t_cb = -r_wc.T @ cam_w
    from sitepose.core.camera import PinholeCamera

    cam = PinholeCamera(K_TRUE[0, 0], K_TRUE[1, 1], K_TRUE[0, 2], K_TRUE[1, 2], W, H, tuple(DIST_TRUE))
    img = render_view(cv2.Rodrigues(r_cb)[0].ravel(), t_cb, seed=3)
    gp = ground_pose(img, cam, SPEC)
    assert gp.height_m == pytest.approx(height, abs=0.01)
    assert gp.pitch_deg == pytest.approx(35.0, abs=0.2) and gp.roll_deg == pytest.approx(3.0, abs=0.2)
    np.testing.assert_allclose(gp.world_from_camera[:3, 3], cam_w, atol=0.01)


def test_cli_board_calibrate_ground_and_rig(views, tmp_path):
    res = runner.invoke(app, ["markers", "board", "--out", str(tmp_path / "board.png"), "--board", SPEC.text(),
                              "--dpi", "300"])
    assert res.exit_code == 0, res.output
    assert "print at 100 %" in res.output and (tmp_path / "board.yaml").is_file()
    assert cv2.imread(str(tmp_path / "board.png")).shape[1] == round((0.36 + 0.02) / 0.0254 * 300)
    res = runner.invoke(app, ["markers", "board", "--out", str(tmp_path / "board.pdf"), "--board", SPEC.text()])
    assert res.exit_code == 0 and (tmp_path / "board.pdf").read_bytes()[:4] == b"%PDF"
    folder = tmp_path / "views"
    folder.mkdir()
    for name, img in views:
        cv2.imwrite(str(folder / f"{name}.png"), img)
    out = tmp_path / "camera.yaml"
    res = runner.invoke(app, ["markers", "calibrate", str(folder), "--board", str(tmp_path / "board.yaml"),
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = yaml.safe_load(out.read_text())
    assert data["camera"]["fx_px"] == pytest.approx(1010.0, rel=0.005) and data["calibration"]["rms_px"] < 0.1
    assert len(data["calibration"]["per_view_rms_px"]) == 12
    few = tmp_path / "few"
    few.mkdir()
    for name, img in views[:3]:
        cv2.imwrite(str(few / f"{name}.png"), img)
    res = runner.invoke(app, ["markers", "calibrate", str(few), "--board", SPEC.text(), "--out",
                              str(tmp_path / "c2.yaml")])
    assert res.exit_code == 2 and "only 3 view" in res.output and not (tmp_path / "c2.yaml").exists()
    # Ground pose into the same file; a rig pointing at it takes its intrinsics and gravity.
    r_cb = cv2.Rodrigues(np.array([np.radians(-55.0), 0.0, 0.0]))[0]  # the board's z (down) at 35 deg below
    img = render_view(cv2.Rodrigues(r_cb)[0].ravel(), np.array([-0.18, -0.07, 0.9]), seed=9)
    cv2.imwrite(str(tmp_path / "ground.png"), img)
    res = runner.invoke(app, ["markers", "ground-pose", str(tmp_path / "ground.png"), "--camera", str(out),
                              "--board", SPEC.text()])
    assert res.exit_code == 0, res.output
    data = yaml.safe_load(out.read_text())
    assert data["world_from_camera"]["pitch_deg"] == pytest.approx(35.0, abs=0.5)
    rig = rig_from_dict({"tag_size_m": 0.15, "links": {"boom": {"tags": [0, 1]}}, "camera": "camera.yaml"},
                        str(tmp_path / "rig.yaml"))
    assert rig.camera.fx == pytest.approx(data["camera"]["fx_px"])
    g = rig.gravity_camera  # down, in the camera frame: mostly +y and +z for a camera pitched down
    assert g[1] > 0.7 and g[2] > 0.4 and abs(np.degrees(np.arcsin(g[2])) - 35.0) < 0.5
