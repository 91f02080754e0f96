"""Video -> poses.jsonl -> ``ergo score``: the scores of ``ergo video`` and of ``ergo score`` on its poses agree
exactly, with joints not seen (null) included; records follow output contract v2 (t_s, clock, reason, CSV)."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.core.skeleton import JOINTS
from sitepose.ergonomics.backends.base import PersonPose3D
from sitepose.ergonomics.video import analyse_frames
from sitepose.io.results import read_jsonl
from sitepose.io.video import Frame
from sitepose.synthetic.workers import activity_motion

runner = CliRunner()
PHOTOS = Path(__file__).parent / "data" / "ergo" / "photos"
KEYS = ("score", "score_best", "score_worst", "assumed", "side", "action_level")


def _same_scores(video_recs, score_recs):
    by_key = {(r["frame"], r["person"]): r for r in score_recs}
    n = 0
    for v in video_recs:
        if not v.get("reba"):
            continue
        s = by_key[(v["frame"], v["person"])]
        for m in ("reba", "rula"):
            assert {k: v[m][k] for k in KEYS} == {k: s[m][k] for k in KEYS}
            assert v[m]["left"] == s[m]["left"] and v[m]["right"] == s[m]["right"]
        assert v["angles"] == s["angles"]
        assert (v["t_s"], v["clock"]) == (s["t_s"], s["clock"])
        n += 1
    return n


def test_round_trip_with_unseen_joints_and_variable_frame_times(tmp_path):
    m = activity_motion("tying_rebar", 5, rng=3)
    times = [0.0, 0.031, 0.070, 0.101, 0.180]  # a phone's variable frame rate: kept, not index / fps
    frames = [Frame(i, t, np.zeros((360, 480, 3), np.uint8)) for i, t in enumerate(times)]
    hidden = {1: ["l_knee", "l_ankle"], 3: ["r_hand", "l_hand"], 4: ["l_hip", "r_hip", "pelvis"]}

    def backend_for():
        k = iter(range(5))

        def backend(image):
            i = next(k)
            j = m.joints_m[i] + np.random.default_rng(i).normal(0, 0.013, (18, 3))  # not on a 0.1 mm grid
            j[[JOINTS.index(n) for n in hidden.get(i, [])]] = np.nan
            kp = np.column_stack([np.linspace(150, 300, 18), np.linspace(40, 320, 18)])
            return [PersonPose3D(j, kp, np.full(18, 0.9), (140.0, 30.0, 310.0, 330.0), 7)]
        return backend

    analyse_frames(frames, 30.0, tmp_path / "v", backend_for(), overlay=False)
    video = read_jsonl(tmp_path / "v" / "poses.jsonl")
    assert [r["t_s"] for r in video] == times and {r["clock"] for r in video} == {"stream"}
    assert all(r["reason"] is None for r in video)
    assert video[1]["xyz_m"][JOINTS.index("l_knee")] == [None, None, None]
    assert "l_knee_flexion_deg" in video[1]["reba"]["assumed"]
    out = tmp_path / "scores.jsonl"
    res = runner.invoke(app, ["ergo", "score", str(tmp_path / "v" / "poses.jsonl"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert _same_scores(video, read_jsonl(out)) == 5
    with open(out.with_suffix(".csv")) as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["t_s"]) for r in rows] == times and rows[1]["reason"] == ""
    assert (tmp_path / "v" / "poses.csv").is_file()


def test_round_trip_through_the_cli_on_a_real_photo(tmp_path):
    pytest.importorskip("mediapipe")
    src = tmp_path / "frames"
    src.mkdir()
    shutil.copy(PHOTOS / "zidane.jpg", src / "000.jpg")
    res = runner.invoke(app, ["ergo", "video", str(src), "--out", str(tmp_path / "v"), "--no-overlay"])
    assert res.exit_code == 0, res.output
    video = read_jsonl(tmp_path / "v" / "poses.jsonl")
    assert len([r for r in video if r.get("reba")]) == 2
    out = tmp_path / "scores.jsonl"
    res = runner.invoke(app, ["ergo", "score", str(tmp_path / "v" / "poses.jsonl"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert _same_scores(video, read_jsonl(out)) == 2
