import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.errors import InputError, ModelWeightsError
from sitepose.keypoints.dataset import CropSampler, load_coco
from sitepose.keypoints.hourglass import HourglassConfig, StackedHourglass, get_config
from sitepose.keypoints.modelfile import DEFAULT_MODEL, KeypointModel, load_model, save_model
from sitepose.keypoints.predict import Predictor
from sitepose.keypoints.train import train_network

DATA = Path(__file__).parent / "data" / "keypoints"
TINY = get_config("tiny")
runner = CliRunner()


def test_configs_and_shapes():
    paper = get_config("paper")
    assert (paper.n_stacks, paper.channels, paper.input_px) == (4, 256, 256)
    net = StackedHourglass(TINY).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, TINY.input_px, TINY.input_px))
    assert out.shape == (2, TINY.n_stacks, 4, TINY.input_px // 4, TINY.input_px // 4)
    with pytest.raises(ValueError):
        HourglassConfig(input_px=100)


def test_crop_targets_follow_the_keypoints():
    recs = load_coco(DATA / "site")
    s = CropSampler(recs, 64, 1.0, augment=False)
    x, target, w = s[0]
    assert x.shape == (3, 64, 64) and target.shape == (4, 16, 16)
    from sitepose.keypoints.heatmaps import decode_heatmaps

    pts, _ = decode_heatmaps(target[w > 0])
    assert len(pts) >= 3 and np.all((pts >= 0) & (pts <= 15))


def test_training_lowers_loss_and_is_deterministic(tmp_path):
    torch.set_num_threads(1)
    recs = load_coco(DATA / "site") + load_coco(DATA / "lab")
    _net1, rep1 = train_network(recs, TINY, steps=25, batch=5, lr=3e-3, seed=3, augment=False)
    assert np.mean(rep1.losses[-5:]) < 0.7 * np.mean(rep1.losses[:3])
    net2, _ = train_network(recs, TINY, steps=4, batch=5, seed=4, checkpoint=tmp_path / "c.ckpt")
    net3, _ = train_network(recs, TINY, steps=4, batch=5, seed=4)
    for a, b in zip(net2.state_dict().values(), net3.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)
    # Resuming a finished checkpoint with more steps continues from step 4.
    _, rep4 = train_network(recs, TINY, steps=6, batch=5, seed=4, checkpoint=tmp_path / "c.ckpt", resume=True)
    assert rep4.steps == 6 and len(rep4.losses) == 6


def test_training_in_pieces_equals_one_run(tmp_path):
    """A run stopped by its time budget and resumed (same --steps) ends with the weights of one uninterrupted run."""
    torch.set_num_threads(1)
    recs = load_coco(DATA / "site") + load_coco(DATA / "lab")
    ckpt = tmp_path / "p.ckpt"
    _, rep1 = train_network(recs, TINY, steps=5, batch=3, seed=7, checkpoint=ckpt, time_budget_s=1e-9)
    assert rep1.steps == 1 and torch.load(ckpt, weights_only=True)["step"] == 1
    pieces, rep = train_network(recs, TINY, steps=5, batch=3, seed=7, checkpoint=ckpt, resume=True)
    whole, rep_whole = train_network(recs, TINY, steps=5, batch=3, seed=7)
    assert rep.steps == 5 and rep.losses == pytest.approx(rep_whole.losses, rel=1e-5)
    for a, b in zip(pieces.state_dict().values(), whole.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)


def test_detector_loss_supervises_every_stack():
    from sitepose.keypoints.train import detector_loss

    target = torch.rand(2, 3, 8, 8)
    mask = (torch.rand(2, 8, 8) > 0.5).float()
    perfect = target[:, None].repeat(1, 2, 1, 1, 1)
    assert float(detector_loss(perfect, target, mask)) == 0.0
    off_first = perfect.clone()
    off_first[:, 0] += 0.5  # only the intermediate stack is wrong: the loss must see it
    assert float(detector_loss(off_first, target, mask)) > 1.0
    # One stack: the heatmap L2 (x 100) plus the masked L1 of the two log sizes, summed per pixel.
    p1 = perfect[:, :1] + 0.1
    want = 0.01 * 100.0 + 2 * 0.1
    assert float(detector_loss(p1, target, mask)) == pytest.approx(want, rel=1e-5)


def test_finetuning_starts_from_the_given_weights():
    recs = load_coco(DATA / "site")
    base, _ = train_network(recs, TINY, steps=3, batch=2, seed=1)
    tuned, _ = train_network(recs, TINY, steps=1, batch=2, lr=1e-9, seed=2, init=base)
    fresh, _ = train_network(recs, TINY, steps=1, batch=2, lr=1e-9, seed=2)
    w = "heads.0.weight"
    torch.testing.assert_close(tuned.state_dict()[w], base.state_dict()[w], atol=1e-6, rtol=0)
    assert not torch.allclose(fresh.state_dict()[w], base.state_dict()[w])
    other = HourglassConfig("other", n_stacks=1, channels=8, input_px=64, depth=2)
    with pytest.raises(ValueError, match="differs"):
        train_network(recs, other, steps=1, batch=2, init=base)


def test_detector_training_runs():
    cfg = HourglassConfig("d", n_stacks=2, channels=16, input_px=64, n_keypoints=3, depth=2)
    _net, rep = train_network(load_coco(DATA / "multi"), cfg, kind="detector", steps=3, batch=2)
    assert rep.steps == 3 and np.isfinite(rep.losses).all()


def _match_rate(model, folder):
    pred = Predictor(model)
    hits, total, found, machines = 0, 0, 0, 0
    for r in load_coco(folder):
        out = pred.predict(cv2.imread(str(r.path)))
        for a in r.annotations:
            machines += 1
            lab = a.keypoints[:, 2] > 0
            total += int(lab.sum())
            if not out:
                continue
            err = [np.linalg.norm(p.keypoints_px - a.keypoints[:, :2], axis=1) for p in out]
            best = min(err, key=lambda e: e[lab].mean())
            ok = best[lab] <= 0.1 * max(a.bbox_px[2:])
            found += bool(ok.mean() >= 0.5)
            hits += int(ok.sum())
    return hits / total, found / machines


def test_shipped_model_finds_machines_and_places_keypoints():
    model = load_model()
    assert model.detector is not None and model.lifting is not None
    pck_site, found_site = _match_rate(model, DATA / "site")
    pck_lab, found_lab = _match_rate(model, DATA / "lab")
    pck_multi, found_multi = _match_rate(model, DATA / "multi")
    assert pck_site >= 0.9 and pck_lab >= 0.9 and found_site == 1 and found_lab == 1  # measured: 1.0 and 1.0
    # Two-machine images are the weak spot of the shipped models (README, keypoints section): measured 0.625, 0.75
    # (v1: 0.375, 0.5).
    assert pck_multi >= 0.5 and found_multi >= 0.5


def test_shipped_model_3d_by_fit_and_lifting():
    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import RigidTransform
    from sitepose.io.machines import load_machine

    pred = Predictor(load_model())
    errors = []
    for r in load_coco(DATA / "site"):
        a = r.annotations[0]
        cam = PinholeCamera.from_dict(r.camera)
        wfc = RigidTransform.from_matrix(r.world_from_camera, "world", "camera")
        out = pred.predict(cv2.imread(str(r.path)), cam, wfc, load_machine(a.machine), lift=True)
        assert len(out) == 1
        d = out[0].to_dict()
        assert set(d["keypoints_px"]) == {"boom_foot", "boom_stick", "stick_bucket", "bucket_tip"}
        errors.append(np.linalg.norm(out[0].joints_m - a.keypoints_cam_m, axis=1).mean())
        reproj = cam.project(out[0].joints_m)
        assert np.median(np.linalg.norm(reproj - out[0].keypoints_px, axis=1)) < 0.05 * max(a.bbox_px[2:])
        assert out[0].joints_lifted_m.shape == (4, 3)
    # Metres, camera 10 m away; the 2D errors bound these: measured 1.50, 0.19 and 0.17 m (2D errors of at most
    # 3.6 px: a few px on an occluded joint can move the depth by a metre, README "noise floor").
    assert np.median(errors) < 0.5 and max(errors) < 2.5


def test_no_excavator_gives_empty_result():
    pred = Predictor(load_model())
    assert pred.predict(np.full((256, 256, 3), 128, np.uint8)) == []


def test_wrong_model_files(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a model at all")
    with pytest.raises(ModelWeightsError, match="bad.pt"):
        load_model(bad)
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(ModelWeightsError, match="not a sitepose keypoints model"):
        load_model(other)
    with pytest.raises(ModelWeightsError, match="no such model"):
        load_model(tmp_path / "missing.pt")
    res = runner.invoke(app, ["keypoints", "predict", str(DATA / "site" / "images"), "--out",
                              str(tmp_path / "o.jsonl"), "--model", str(bad)])
    assert res.exit_code == 2 and "error:" in res.output and "Traceback" not in res.output


def test_model_file_roundtrip_and_onnx_parity(tmp_path):
    from sitepose.keypoints.export import export_onnx, onnx_parity
    from sitepose.keypoints.lifting import LiftingConfig, LiftingNet

    m = KeypointModel(StackedHourglass(TINY).eval(), None, LiftingNet(LiftingConfig(hidden=32)).eval(), {"a": 1})
    path = save_model(tmp_path / "m.pt", m)
    m2 = load_model(path)
    assert m2.meta == {"a": 1} and m2.detector is None
    diffs = onnx_parity(m2, export_onnx(m2, tmp_path / "onnx"))
    assert set(diffs) == {"keypoints", "lifting"} and max(diffs.values()) < 1e-4
    res = runner.invoke(app, ["keypoints", "export", "--model", str(path), "--out", str(tmp_path / "o2")])
    assert res.exit_code == 0 and "keypoints.onnx" in res.output


def test_cli_predict_folder_with_a_corrupt_image_and_overlay(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    shutil.copy(DATA / "site" / "images" / "000000.jpg", folder / "a.jpg")
    (folder / "b.png").write_bytes(b"\x89PNG broken")
    cam = tmp_path / "cam.json"
    r = load_coco(DATA / "site")[0]
    cam.write_text(json.dumps({"camera": r.camera, "world_from_camera": r.world_from_camera.tolist()}))
    out = tmp_path / "o.jsonl"
    res = runner.invoke(app, ["keypoints", "predict", str(folder), "--out", str(out), "--overlay",
                              str(tmp_path / "ov"), "--camera", str(cam), "--machine", r.annotations[0].machine])
    assert res.exit_code == 0, res.output
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(lines) == 2
    assert lines[0]["machines"] and "joints_m" in lines[0]["machines"][0]
    assert lines[0]["clock"] == "stream" and lines[0]["reason"] is None
    assert lines[1]["gap"]["first_frame"] == lines[1]["gap"]["last_frame"] == 1
    assert "cannot decode" in lines[1]["gap"]["reason"] and "lost 1 frame(s) in 1 gap" in res.output
    assert (tmp_path / "ov" / "000000.png").is_file()


def test_cli_evaluate_and_train(tmp_path):
    res = runner.invoke(app, ["keypoints", "evaluate", "--data", str(DATA / "site"), "--out",
                              str(tmp_path / "e.json"), "--threads", "1"])
    assert res.exit_code == 0, res.output
    tables = json.loads((tmp_path / "e.json").read_text())
    assert tables["summary"]["images"] == 3 and len(tables["per_joint"]) == 4
    assert "oks_visible" in tables["summary"]
    res = runner.invoke(app, ["keypoints", "train", "--data", str(DATA / "site"), "--out", str(tmp_path / "m.pt"),
                              "--config", "tiny", "--parts", "keypoints", "--steps", "2", "--threads", "1"])
    assert res.exit_code == 0, res.output
    assert load_model(tmp_path / "m.pt").meta["train"]["keypoints"]["steps"] == 2
    res = runner.invoke(app, ["keypoints", "train", "--data", str(tmp_path / "nothing"), "--out",
                              str(tmp_path / "x.pt")])
    assert res.exit_code == 2 and "error:" in res.output


def test_default_model_is_shipped_small():
    assert DEFAULT_MODEL.is_file() and DEFAULT_MODEL.stat().st_size < 8_000_000


def test_shipped_models_load_by_name():
    from sitepose.keypoints.modelfile import shipped_models

    assert {"compact", "randomised", "wide"} <= set(shipped_models())
    compact, default = load_model("compact"), load_model()
    assert compact.keypoints.config.name == "compact" and default.keypoints.config.name == "wide"
    assert compact.detector is not None and compact.lifting is not None
    with pytest.raises(ModelWeightsError, match="no such model"):
        load_model("no-such-shipped-model")


def _tiny_model(seed: int = 0) -> KeypointModel:
    torch.manual_seed(seed)
    return KeypointModel(StackedHourglass(TINY).eval())


def test_flip_test_makes_keypoints_mirror_exactly():
    # Averaging a crop's heatmaps with its mirror's makes the prediction equivariant to a left-right flip of the
    # image; a single pass of an (untrained) network is not.
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 255, (96, 120, 3), dtype=np.uint8), (0, 0), 2.0)
    box = np.array([20.0, 15.0, 60.0, 50.0])
    mirrored_box = np.array([120 - 20.0 - 60.0, 15.0, 60.0, 50.0])

    def mirror(p):
        return np.column_stack([120 - 1 - p[:, 0], p[:, 1]])

    gaps = {}
    for flip in (True, False):
        pred = Predictor(_tiny_model(), flip_test=flip)
        p1, c1 = pred.keypoints(img, [box])
        p2, c2 = pred.keypoints(np.ascontiguousarray(img[:, ::-1]), [mirrored_box])
        gaps[flip] = np.abs(mirror(p1[0]) - p2[0]).max()
        if flip:
            np.testing.assert_allclose(c1, c2, atol=1e-5)
    assert gaps[True] < 1e-3 and gaps[False] > gaps[True]


def test_duplicate_detections_of_one_machine_are_merged():
    from sitepose.keypoints.predict import Detection

    pred = Predictor(_tiny_model(), min_confidence=0.0)
    img = np.full((64, 64, 3), 100, np.uint8)
    box = np.array([10.0, 10.0, 40.0, 40.0])
    pred.detect = lambda image: [Detection(box, 0.9), Detection(box + [1, 0, 0, 0], 0.8),
                                 Detection(np.array([30.0, 30.0, 20.0, 20.0]), 0.7)]
    out = pred.predict(img)
    assert [round(m.score, 1) for m in out] == [0.9, 0.7]  # the near copy of the first box is dropped
    pred.duplicate_dist = 0.0
    assert len(pred.predict(img)) == 3


def test_evaluate_reports_medians_beside_means():
    from sitepose.keypoints.evaluate import evaluate

    res = evaluate(load_coco(DATA / "site"), Predictor(load_model()), lift=False)
    rows = res.records
    err = np.concatenate([r["err_px"][r["vis"] > 0] for r in rows])
    assert res.summary["median_err_px"] == pytest.approx(np.median(err))
    assert res.summary["mean_err_px"] == pytest.approx(err.mean())
    fit = [r["err3d_fit_mm"].mean() for r in rows if "err3d_fit_mm" in r]
    assert fit and res.summary["median_err3d_fit_mm"] == pytest.approx(np.median(fit))
    rel = np.stack([r["err3d_fit_rootrel_mm"] for r in rows if "err3d_fit_rootrel_mm" in r])
    assert rel.shape == (len(fit), 3) and res.summary["mean_err3d_fit_rootrel_mm"] == pytest.approx(rel.mean())
    assert res.per_joint[0]["err3d_fit_rootrel_mm"] is None
    assert res.per_joint[3]["err3d_fit_rootrel_mm"] == pytest.approx(rel[:, 2].mean())


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=27, max_size=27))
def test_root_relative_error_ignores_where_the_pose_is(v):
    from sitepose.keypoints.evaluate import root_relative_err_mm

    truth, pred, shift = np.reshape(v[:12], (4, 3)), np.reshape(v[12:24], (4, 3)), np.array(v[24:])
    e = root_relative_err_mm(pred, truth)
    assert e.shape == (3,) and np.allclose(root_relative_err_mm(pred + shift, truth), e, atol=1e-6)
    assert np.allclose(root_relative_err_mm(truth + shift, truth), 0, atol=1e-6)
    moved = truth.copy()
    moved[3] += shift  # only the tip moves: that joint's error is the move, the others none
    assert np.allclose(root_relative_err_mm(moved, truth), [0, 0, np.linalg.norm(shift) * 1000], atol=1e-6)


def test_evaluate_splits_machines_found_by_machines_in_view():
    from types import SimpleNamespace

    from sitepose.keypoints.evaluate import evaluate
    from sitepose.keypoints.predict import MachinePrediction

    records = load_coco(DATA / "multi")
    queue = iter(records)

    def first_machine_only(image, fit=False):  # an oracle that reports the truth of the first machine alone
        a = next(queue).annotations[0]
        return [MachinePrediction(np.asarray(a.bbox_px), 1.0, a.keypoints[:, :2].copy(), np.ones(4))]

    oracle = SimpleNamespace(predict=first_machine_only, model=SimpleNamespace(lifting=None))
    res = evaluate(records, oracle, three_d=False)
    rows = {d["machines_in_image"]: d for d in res.summary["by_machines_in_image"]}
    assert set(rows) == {2} and rows[2]["images"] == 2
    assert rows[2]["found_rate"] == 0.5 and rows[2]["found_with_pck0.1_rate"] == 0.5
    assert res.summary["found_rate"] == 0.5 and res.summary["mean_err_px"] == 0.0
    assert res.summary["noise_model"]["outlier_rate"] == 0.0
    assert rows[2]["mean_err_px"] == 0.0 and rows[2]["share_of_err_sum"] is None     # no error to share


def test_evaluate_splits_the_2d_error_by_machines_in_view():
    from types import SimpleNamespace

    from sitepose.keypoints.evaluate import evaluate
    from sitepose.keypoints.predict import MachinePrediction

    records = load_coco(DATA / "site") + load_coco(DATA / "multi")
    shift = {r.path: (1.0 if len(r.annotations) == 1 else 3.0) for r in records}
    queue = iter(records)

    def shifted_truth(image, fit=False):  # every machine's truth, 1 px off alone in view, 3 px off beside another
        r = next(queue)
        return [MachinePrediction(np.asarray(a.bbox_px), 1.0, a.keypoints[:, :2] + [shift[r.path], 0.0],
                                  np.ones(4)) for a in r.annotations]

    oracle = SimpleNamespace(predict=shifted_truth, model=SimpleNamespace(lifting=None))
    rows = {d["machines_in_image"]: d for d in evaluate(records, oracle, three_d=False).summary["by_machines_in_image"]}
    assert rows[1]["mean_err_px"] == pytest.approx(1.0) and rows[2]["mean_err_px"] == pytest.approx(3.0)
    n1, n2 = (sum(int((a.keypoints[:, 2] > 0).sum()) for r in records for a in r.annotations
                  if (len(r.annotations) == 1) == single) for single in (True, False))
    assert rows[2]["share_of_err_sum"] == pytest.approx(3 * n2 / (n1 + 3 * n2))
    assert rows[1]["share_of_err_sum"] + rows[2]["share_of_err_sum"] == pytest.approx(1.0)


def test_predictor_settings_come_from_the_model_file_unless_given():
    from dataclasses import replace

    from sitepose.keypoints.predict import Predictor as P

    m = load_model()
    assert P(m).det_threshold == m.meta["predictor"]["det_threshold"]
    tuned = replace(m, meta={**m.meta, "predictor": {"det_threshold": 0.42, "flip_test": False}})
    p = P(tuned)
    assert (p.det_threshold, p.flip_test, p.duplicate_dist) == (0.42, False, P.DEFAULTS["duplicate_dist"])
    assert P(tuned, det_threshold=0.2, flip_test=True).det_threshold == 0.2
    assert P(replace(m, meta={})).det_threshold == P.DEFAULTS["det_threshold"]
    img = np.full((128, 128, 3), 120, np.uint8)
    assert P(m, det_threshold=1.01).predict(img) == []  # no detector score reaches it


def test_onnxruntime_backend_gives_the_torch_outputs():
    model = load_model()
    a, b = Predictor(model, backend="torch"), Predictor(model, backend="onnxruntime")
    n = 0
    for folder in ("site", "multi", "lab"):
        for r in load_coco(DATA / folder):
            img = cv2.imread(str(r.path))
            pa, pb = a.predict(img), b.predict(img)
            assert len(pa) == len(pb)
            for x, y in zip(pa, pb, strict=True):
                np.testing.assert_allclose(y.keypoints_px, x.keypoints_px, atol=1e-2)
                np.testing.assert_allclose(y.confidence, x.confidence, atol=1e-4)
                n += 1
    assert n >= 6
    with pytest.raises(InputError, match="backend"):
        Predictor(model, backend="tensorrt")


class _ColourDots(torch.nn.Module):
    """A stand-in keypoint network that is exactly equivariant: heatmap k is the crop's red, green, blue and white
    content (pooled to the heatmap size), so each keypoint is the centre of a dot of that colour."""

    def __init__(self):
        super().__init__()
        self.config = HourglassConfig("dots", n_stacks=1, channels=8, input_px=64, depth=2)

    def forward(self, x):
        white = x.min(1).values
        maps = torch.stack([x[:, 0] - white, x[:, 1] - white, x[:, 2] - white, white], 1)
        return torch.nn.functional.avg_pool2d(maps, 4)[:, None]


def test_rotated_views_are_warped_back_onto_the_upright_crop():
    truth = np.array([[100.0, 150.0], [170.0, 110.0], [140.0, 175.0], [95.0, 95.0]])
    yy, xx = np.mgrid[0:256, 0:256]
    img = np.zeros((256, 256, 3))
    for (x, y), bgr in zip(truth, [(0, 0, 1), (0, 1, 0), (1, 0, 0), (1, 1, 1)], strict=True):
        img += np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 20.0**2))[..., None] * np.array(bgr)
    img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
    model = KeypointModel(_ColourDots().eval())
    box = [Predictor(model, backend="torch").detect(img)[0].bbox_px]   # no detector: the whole image
    base, _ = Predictor(model, backend="torch").keypoints(img, box)
    assert np.abs(base[0] - truth).max() < 0.25
    for rot in [(20.0,), (-12.0, 12.0)]:
        got, _ = Predictor(model, rotations_deg=rot, backend="torch").keypoints(img, box)
        # Measured within 0.6 px (bilinear warps of a 16 px heatmap); a view left unwarped would pull the fused
        # peak by several px (a 20 deg view moves a dot 50 px from the centre by 17 px).
        assert np.abs(got[0] - truth).max() < 1.0
