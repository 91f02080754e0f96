"""A stage whose output is a folder (ergo video): moved into place whole, skipped when complete, replaced whole
by --force, and the same files as the single command's."""

from __future__ import annotations

import json

import yaml

from batch_inputs import marker_clips, single_command
from sitepose.batch.hashing import record_path
from sitepose.batch.manifest import load_manifest
from sitepose.batch.report import headline
from sitepose.batch.runner import run_batch


def test_folder_output_move_skip_force(tmp_path):
    marker_clips(tmp_path / "vids", names=("clip",), frames=3)
    mpath = tmp_path / "m.yaml"
    mpath.write_text(yaml.safe_dump({"out": "out", "jobs": [
        {"stage": "ergo video", "inputs": ["vids"], "options": {"no_overlay": True}}]}))
    m = load_manifest(mpath)
    (row,) = run_batch(m, workers=1).rows
    assert row["state"] == "done", row
    folder = m.root / "ergo-video" / "clip"
    ref = single_command(["ergo", "video", str(tmp_path / "vids" / "clip.avi"), "--no-overlay"], tmp_path / "ref",
                         "clip")
    for name in ("poses.jsonl", "poses.csv"):
        assert (folder / name).read_bytes() == (ref / name).read_bytes()
    rec = json.loads(record_path(folder).read_text())
    assert {"poses.jsonl", "poses.csv", "report.html"} <= {k.split("/")[-1] for k in rec["outputs"]}
    assert all(k.startswith("clip/") for k in rec["outputs"])
    fig = headline("ergo video", folder)
    assert fig["frames"] == 3 and fig["scored_poses"] == 0 and fig["reba_high"] == 0   # no worker in the clip

    (row,) = run_batch(m, workers=1).rows
    assert row["state"] == "skipped"
    (folder / "stale.txt").write_text("from before")   # --force replaces the folder whole
    (row,) = run_batch(m, workers=1, force=True).rows
    assert row["state"] == "done" and not (folder / "stale.txt").exists()
    assert (folder / "poses.jsonl").read_bytes() == (ref / "poses.jsonl").read_bytes()
    assert sorted(p.name for p in folder.parent.iterdir()) == ["clip", "clip.sitepose-task.json"]
