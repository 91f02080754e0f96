from pathlib import Path

import pytest
from typer.testing import CliRunner

from sitepose.cli.main import app

DATA = Path(__file__).parent / "data" / "keypoints"


def test_train_detector_alone_needs_init_and_says_so_before_training(tmp_path):
    r = CliRunner().invoke(app, ["keypoints", "train", "--data", str(DATA / "site"), "--out", str(tmp_path / "m.pt"),
                                 "--parts", "detector", "--detector-steps", "1"])
    assert r.exit_code == 2 and "--init" in r.output
    assert not list(tmp_path.iterdir())  # nothing trained, nothing written


def test_finetune_needs_init_and_an_unknown_detector_config_is_refused(tmp_path):
    base = ["keypoints", "train", "--data", str(DATA / "site"), "--out", str(tmp_path / "m.pt"), "--steps", "1"]
    r = CliRunner().invoke(app, [*base, "--finetune"])
    assert r.exit_code == 2 and "--init" in r.output
    r = CliRunner().invoke(app, [*base, "--detector-config", "huge"])
    assert r.exit_code == 2 and "--detector-config" in r.output
    assert not list(tmp_path.iterdir())


def test_lifting_trains_with_the_2d_error_model_measured_on_annotated_images(tmp_path):
    import numpy as np

    from sitepose.keypoints.modelfile import load_model

    out = tmp_path / "m.pt"
    r = CliRunner().invoke(app, ["keypoints", "train", "--data", str(DATA / "site"), "--out", str(out),
                                 "--parts", "lifting", "--init", "compact", "--noise-from", str(DATA / "site"),
                                 "--lifting-samples", "1500", "--threads", "1"])
    assert r.exit_code == 0, r.output
    meta = load_model(out).meta
    noise = meta["noise_model"]
    assert meta["train"]["lifting"]["noise"] == noise
    assert meta["train"]["lifting"]["noise_from"] == [str(DATA / "site")]
    assert np.all((np.array(noise["sigma_frac"]) > 0) & (np.array(noise["sigma_frac"]) < 0.05))
    assert 0 <= noise["outlier_rate"] <= 1
    assert {"midsize-20t", "kuka-kr120"} <= set(meta["train"]["lifting"]["machines"])  # --init's machines kept


def _camera_file(tmp_path, folder):
    import json

    from sitepose.keypoints.dataset import load_coco

    r = load_coco(folder)[0]
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps({"camera": r.camera, "world_from_camera": r.world_from_camera.tolist()}))
    return cam, r


def test_predict_writes_contract_v2_angles_and_coco_results_that_pycocotools_loads(tmp_path):
    import contextlib
    import io
    import json

    import numpy as np
    from pycocotools.coco import COCO

    from sitepose.core.kinematics import KEYPOINT_NAMES

    cam, r = _camera_file(tmp_path, DATA / "site")
    out, coco = tmp_path / "o.jsonl", tmp_path / "res.json"
    res = CliRunner().invoke(app, ["keypoints", "predict", str(DATA / "site" / "images"), "--out", str(out),
                                   "--camera", str(cam), "--machine", r.annotations[0].machine,
                                   "--coco-results", str(coco), "--threads", "1", "--choose"])
    assert res.exit_code == 0, res.output
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(rows) == 3 and all(row["clock"] == "stream" and row["reason"] is None for row in rows)
    m = rows[0]["machines"][0]
    f = m["fit"]
    assert f["reason"] is None
    wrap = lambda a: (a + 180) % 360 - 180  # noqa: E731
    assert wrap(f["stick_abs_deg"] - f["boom_abs_deg"] - f["stick_rel_deg"]) == pytest.approx(0, abs=1e-9)
    assert wrap(f["bucket_abs_deg"] - f["stick_abs_deg"] - f["bucket_rel_deg"]) == pytest.approx(0, abs=1e-9)
    # The absolute angles are the inclinations of the reported 3D links (camera frame -> world by the camera file).
    wfc = np.array(json.loads(cam.read_text())["world_from_camera"])
    j = np.array([m["joints_m"][n] for n in KEYPOINT_NAMES]) @ wfc[:3, :3].T + wfc[:3, 3]
    d = np.diff(j, axis=0)
    h = np.radians(f["heading_deg"])
    incl = np.degrees(np.arctan2(d[:, 2], d[:, 0] * np.cos(h) + d[:, 1] * np.sin(h)))  # along the arm's heading
    np.testing.assert_allclose(incl, [f["boom_abs_deg"], f["stick_abs_deg"], f["bucket_abs_deg"]], atol=1e-6)
    assert set(m["occluded"]) == set(KEYPOINT_NAMES)
    gt = COCO()
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(DATA / "site" / "annotations.json"))
        dt = gt.loadRes(str(coco))
    assert len(dt.getAnnIds()) == sum(len(row["machines"]) for row in rows)
    assert set(dt.getImgIds()) <= set(gt.getImgIds())


@pytest.mark.parametrize(("option", "value", "message"), [("--det-threshold", "1.5", "--det-threshold: must be in"),
                                                          ("--threads", "0", "--threads: must be in"),
                                                          ("--rotations", "-120", "--rotations: must be in")])
def test_predict_option_out_of_range_is_one_error_line_and_exit_2(tmp_path, option, value, message):
    res = CliRunner().invoke(app, ["keypoints", "predict", str(DATA / "site" / "images"), "--out",
                                   str(tmp_path / "o.jsonl"), f"{option}={value}"])
    assert res.exit_code == 2 and message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o.jsonl").exists()
