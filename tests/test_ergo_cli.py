"""``sitepose ergo`` commands through typer's CliRunner."""

import json
from pathlib import Path

from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.core.skeleton import JOINTS
from sitepose.ergonomics import RebaInputs, RulaInputs
from sitepose.ergonomics.posefile import poses_to_dict
from sitepose.io.results import read_jsonl
from sitepose.synthetic.workers import activity_motion

runner = CliRunner()


def _poses(tmp_path, name="drilling_bent_over", n=6):
    m = activity_motion(name, n, rng=0)
    path = tmp_path / "poses.json"
    path.write_text(json.dumps(poses_to_dict(m.joints_m)))
    return path, m


def test_score_writes_one_line_per_pose_with_the_contract(tmp_path):
    path, _ = _poses(tmp_path)
    out = tmp_path / "scores.jsonl"
    res = runner.invoke(app, ["ergo", "score", str(path), "--out", str(out), "--load-kg", "6", "--coupling", "1"])
    assert res.exit_code == 0, res.output
    rows = read_jsonl(out)
    assert len(rows) == 6
    r = rows[0]
    for key in ("score", "action_level", "risk", "trunk", "neck", "legs", "upper_arm", "table_a", "table_b",
                "table_c", "left", "right", "side"):
        assert key in r["reba"]
    for key in ("score", "action_level", "table_a", "table_b", "table_c", "wrist_twist"):
        assert key in r["rula"]
    fields = set(RebaInputs.__dataclass_fields__) | set(RulaInputs.__dataclass_fields__)
    assert fields <= set(r["angles"]["left"]) and "load_kg" in r["angles"]["not_observed"]
    assert r["angles"]["left"]["load_kg"] == 6.0 and r["reba"]["load_force"] == 1 and r["reba"]["coupling"] == 1
    assert r["reba"]["score"] == max(r["reba"]["left"]["score"], r["reba"]["right"]["score"])


def test_score_out_without_jsonl_keeps_its_whole_name_for_the_csv(tmp_path):
    path, _ = _poses(tmp_path, n=2)
    for name in ("run.2026", "run.2027"):
        res = runner.invoke(app, ["ergo", "score", str(path), "--out", str(tmp_path / name)])
        assert res.exit_code == 0, res.output
    assert sorted(p.name for p in tmp_path.glob("run.*")) == ["run.2026", "run.2026.csv", "run.2027", "run.2027.csv"]


def test_score_context_yaml_and_bad_key(tmp_path):
    path, _ = _poses(tmp_path)
    ctx = tmp_path / "ctx.yaml"
    ctx.write_text("load_kg: 12\nstatic_over_1min: true\n")
    out = tmp_path / "s.jsonl"
    res = runner.invoke(app, ["ergo", "score", str(path), "--out", str(out), "--context", str(ctx)])
    assert res.exit_code == 0, res.output
    r = read_jsonl(out)[0]
    assert r["reba"]["load_force"] == 2 and r["reba"]["activity"] == 1 and r["rula"]["score_c"] > r["rula"]["table_a"]
    ctx.write_text("weight: 3\n")
    res = runner.invoke(app, ["ergo", "score", str(path), "--out", str(out), "--context", str(ctx)])
    assert res.exit_code == 2 and "unknown keys" in res.output and "Traceback" not in res.output


def test_score_wrong_joint_count_is_one_line(tmp_path):
    path, _ = _poses(tmp_path)
    doc = json.loads(path.read_text())
    doc["poses"][2]["xyz_m"] = doc["poses"][2]["xyz_m"][:17]
    path.write_text(json.dumps(doc))
    res = runner.invoke(app, ["ergo", "score", str(path), "--out", str(tmp_path / "o.jsonl")])
    assert res.exit_code == 2
    assert "pose 2" in res.output and "expected 18 joints, got 17" in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_score_nan_joint_is_one_line(tmp_path):
    path, _ = _poses(tmp_path)
    doc = json.loads(path.read_text())
    doc["poses"][1]["xyz_m"][JOINTS.index("l_knee")] = [None, 0.0, 1.0]
    path.write_text(json.dumps(doc).replace("null", "NaN"))
    res = runner.invoke(app, ["ergo", "score", str(path), "--out", str(tmp_path / "o.jsonl")])
    assert res.exit_code == 2 and "joint l_knee: NaN or infinite" in res.output and "pose 1" in res.output
    path.write_text(json.dumps(doc))  # a half-null joint is not a joint
    res = runner.invoke(app, ["ergo", "score", str(path), "--out", str(tmp_path / "o.jsonl")])
    assert res.exit_code == 2 and "joint l_knee: expected [x, y, z] numbers or null" in res.output


def test_score_null_joints_are_not_observed_and_give_a_range(tmp_path):
    path, _ = _poses(tmp_path)
    doc = json.loads(path.read_text())
    for name in ("l_knee", "r_knee", "l_ankle", "r_ankle"):
        doc["poses"][1]["xyz_m"][JOINTS.index(name)] = None
    path.write_text(json.dumps(doc))
    out = tmp_path / "o.jsonl"
    res = runner.invoke(app, ["ergo", "score", str(path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    rows = read_jsonl(out)
    full, legs = rows[0], rows[1]
    assert full["reba"]["assumed"] == [] and full["reba"]["score_best"] == full["reba"]["score"]
    nobs = legs["angles"]["not_observed"]
    assert {"l_knee_flexion_deg", "r_knee_flexion_deg", "legs_bilateral", "knee_above_ankle_m"} <= set(nobs)
    assert legs["angles"]["measured"]["l_knee_flexion_deg"] is None
    assert "l_knee_flexion_deg" in legs["reba"]["left"]["assumed"]
    assert "l_knee_flexion_deg" not in legs["rula"]["left"]["assumed"]  # RULA does not use the knee angle
    # worst case: legs unilateral (2) with knees over 60 deg (+2); best: bilateral, straight
    assert legs["reba"]["left"]["legs"] == 4 and legs["reba"]["score_best"] < legs["reba"]["score"]
    assert legs["reba"]["score_best"] <= full["reba"]["score"] <= legs["reba"]["score"]
    assert (out.with_suffix(".csv")).read_text().splitlines()[0].startswith("frame,t_s,clock,person")


def test_score_reads_coco17_and_h36m_layouts_without_hands(tmp_path):
    from sitepose.core.skeleton import COCO17, H36M17

    m = activity_motion("drilling_bent_over", 3, rng=0)
    j = {n: m.joints_m[:, JOINTS.index(n)] for n in JOINTS}
    face = {"nose": j["head"], "l_eye": j["head"], "r_eye": j["head"], "l_ear": j["head"], "r_ear": j["head"]}
    h36m = {"spine": (j["thorax"] + j["pelvis"]) / 2, "neck_nose": j["head"], "head_top": j["head"]}
    for layout, extra in ((COCO17, face), (H36M17, h36m)):
        pts = [[{**j, **extra}[n][i].tolist() for n in layout] for i in range(3)]
        doc = {"joints": list(layout), "poses": [{"frame": i, "xyz_m": p} for i, p in enumerate(pts)]}
        path = tmp_path / "layout.json"
        path.write_text(json.dumps(doc))
        out = tmp_path / "o.jsonl"
        res = runner.invoke(app, ["ergo", "score", str(path), "--out", str(out)])
        assert res.exit_code == 0, res.output
        r = read_jsonl(out)[0]
        # no hands: wrist flexion not measured, named, and scored as the worst case
        assert r["angles"]["measured"]["l_wrist_flexion_deg"] is None
        assert {"l_wrist_flexion_deg", "r_wrist_flexion_deg"} <= set(r["angles"]["not_observed"])
        assert r["reba"]["assumed"] == ["l_wrist_flexion_deg", "r_wrist_flexion_deg"]
        assert r["reba"]["left"]["wrist"] == 2 and r["rula"]["left"]["wrist"] == 3


def test_score_missing_and_garbage_files(tmp_path):
    res = runner.invoke(app, ["ergo", "score", str(tmp_path / "nope.json"), "--out", str(tmp_path / "o.jsonl")])
    assert res.exit_code == 2 and "no such file" in res.output
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    res = runner.invoke(app, ["ergo", "score", str(bad), "--out", str(tmp_path / "o.jsonl")])
    assert res.exit_code == 2 and "not valid JSON" in res.output


def test_synth_then_score_all_activities(tmp_path):
    poses = tmp_path / "all.json"
    res = runner.invoke(app, ["ergo", "synth", "all", "--out", str(poses), "--frames", "3"])
    assert res.exit_code == 0, res.output
    assert len(json.loads(poses.read_text())["poses"]) == 42
    res = runner.invoke(app, ["ergo", "score", str(poses), "--out", str(tmp_path / "s.jsonl")])
    assert res.exit_code == 0 and "42 poses" in res.output
    res = runner.invoke(app, ["ergo", "synth", "juggling", "--out", str(poses)])
    assert res.exit_code == 2 and "unknown" in res.output
    assert {r["person"] for r in read_jsonl(tmp_path / "s.jsonl")} == set(range(14))


def test_video_and_train_lifter_refuse_conflicting_choices_in_one_line(tmp_path):
    res = runner.invoke(app, ["ergo", "video", str(tmp_path / "v.mp4"), "--out", str(tmp_path / "o"),
                              "--lifter", str(tmp_path / "l.pt"), "--model", str(tmp_path / "m.onnx")])
    assert res.exit_code == 2 and "give --model or --lifter, not both" in res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
    for args in ([], [str(tmp_path / "a.json"), "--renders", "2"]):
        res = runner.invoke(app, ["ergo", "train-lifter", *args, "--out", str(tmp_path / "l.pt")])
        assert res.exit_code == 2 and "either annotations to train on or --renders VIEWS" in res.output
    from sitepose.studies.ergonomics_truth import synthetic_coco3d

    ann = tmp_path / "ann.json"
    ann.write_text(json.dumps(synthetic_coco3d(4, rng=0)))
    for args, said in ((["--renders", "2", "--inputs", "world"], "--inputs must be landmarks or joints, got 'world'"),
                       ([str(ann), "--inputs", "landmarks"], "--inputs landmarks needs --renders"),
                       (["--renders", "2", "--test", str(ann)], "--test annotations have no BlazePose landmarks")):
        res = runner.invoke(app, ["ergo", "train-lifter", *args, "--out", str(tmp_path / "l.pt")])
        assert res.exit_code == 2 and said in res.output, res.output
        assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "l.pt").exists()
    photo = Path(__file__).parent / "data" / "ergo" / "photos" / "bus.jpg"
    res = runner.invoke(app, ["ergo", "video", str(photo), "--out", str(tmp_path / "o"),
                              "--lifter", str(tmp_path / "missing.pt")])
    assert res.exit_code != 0 and "missing.pt: no such model file" in res.output and "Traceback" not in res.output


def test_video_runs_without_torch_and_the_lifter_says_what_is_missing(tmp_path, monkeypatch):
    import sys

    photo = Path(__file__).parent / "data" / "ergo" / "photos" / "zidane.jpg"
    monkeypatch.setitem(sys.modules, "torch", None)            # as if torch were not installed
    monkeypatch.delitem(sys.modules, "sitepose.ergonomics.backends.torch", raising=False)
    res = runner.invoke(app, ["ergo", "video", str(photo), "--out", str(tmp_path / "o"), "--no-overlay"])
    assert res.exit_code == 0, res.output
    assert any(r.get("reba") for r in read_jsonl(tmp_path / "o" / "poses.jsonl"))
    res = runner.invoke(app, ["ergo", "video", str(photo), "--out", str(tmp_path / "p"), "--lifter", "shipped"])
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert "needs torch, which this install lacks: pip install 'sitepose[nn]'" in res.output


def test_video_takes_a_calibrated_camera_file_with_its_ground_pose(tmp_path):
    import numpy as np
    import yaml

    from sitepose.cli.ergo import _camera_lens

    a = np.radians(20.0)
    cam_in_world = np.array([[0.0, -np.sin(a), np.cos(a)], [-1.0, 0.0, 0.0], [0.0, -np.cos(a), -np.sin(a)]])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = cam_in_world, [0.0, 0.0, 2.5]
    path = tmp_path / "camera.yaml"
    path.write_text(yaml.safe_dump({"camera": {"fx_px": 1100.0, "fy_px": 1100.0, "cx_px": 640.0, "cy_px": 360.0,
                                               "width_px": 1280, "height_px": 720, "dist": [-0.1, 0.02, 0, 0, 0]},
                                    "world_from_camera": {"matrix": m.tolist(), "pitch_deg": 20.0}}))
    lens = _camera_lens(path)
    assert abs(lens["pitch_down_deg"] - 20.0) < 1e-9 and lens["camera_size_px"] == (1280, 720)
    photo = Path(__file__).parent / "data" / "ergo" / "photos" / "zidane.jpg"
    for lifter in ([], ["--lifter", "shipped"]):
        res = runner.invoke(app, ["ergo", "video", str(photo), "--out", str(tmp_path / "o"), "--no-overlay",
                                  "--camera", str(path), *lifter])
        assert res.exit_code == 0, res.output
        assert any(r.get("reba") for r in read_jsonl(tmp_path / "o" / "poses.jsonl"))
    res = runner.invoke(app, ["ergo", "video", str(photo), "--out", str(tmp_path / "p"), "--camera", str(path),
                              "--focal-px", "900"])
    assert res.exit_code == 2 and "give --camera or --focal-px, not both" in res.output
    path.write_text("camera: {fx_px: -3}\n")
    res = runner.invoke(app, ["ergo", "video", str(photo), "--out", str(tmp_path / "q"), "--camera", str(path)])
    assert res.exit_code == 2 and "camera.yaml" in res.output and "Traceback" not in res.output


def test_video_no_bent_passes_reaches_the_backend(tmp_path, monkeypatch):
    from sitepose.ergonomics.backends import mediapipe as mpb

    seen = []

    class Recording(mpb.MediaPipeBackend):
        def __post_init__(self) -> None:
            seen.append(self.bent_passes)
            super().__post_init__()

    monkeypatch.setattr(mpb, "MediaPipeBackend", Recording)
    photo = Path(__file__).parent / "data" / "ergo" / "photos" / "COCO_val2014_000000000474.jpg"
    for flag in ([], ["--no-bent-passes"]):
        res = runner.invoke(app, ["ergo", "video", str(photo), "--out", str(tmp_path / "o"), "--no-overlay", *flag])
        assert res.exit_code == 0, res.output
    assert seen == [True, False]
