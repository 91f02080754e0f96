"""The local engine on small synthetic jobs: outputs identical to the single commands', resume, changed inputs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from batch_inputs import marker_clips, poses_files, single_command
from sitepose.batch.hashing import record_path
from sitepose.batch.manifest import load_manifest
from sitepose.batch.report import write_report
from sitepose.batch.runner import run_batch
from sitepose.cli.main import app
from sitepose.io.results import read_jsonl

TIMING = {"frames_per_s"}   # wall-clock figures, different on every run of the same command


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("site")
    rig = marker_clips(root / "vids")
    poses_files(root / "poses")
    m = root / "manifest.yaml"
    m.write_text(yaml.safe_dump({"out": "results", "retries": 1, "jobs": [
        {"stage": "markers track", "inputs": ["vids"], "options": {"rig": rig.name, "method": "planar"}},
        {"stage": "ergo score", "name": "scores", "inputs": ["poses/*.json"], "options": {"load_kg": 5}},
    ]}))
    return root, load_manifest(m)


def _summary(path):
    return {k: v for k, v in json.loads(path.read_text()).items() if k not in TIMING}


def test_outputs_identical_to_single_commands_and_resume(site, tmp_path):
    root, m = site
    res = run_batch(m, workers=2)
    assert sorted((r["task"], r["state"], r["attempts"]) for r in res.rows) == [
        ("markers-track/a.jsonl", "done", 1), ("markers-track/b.jsonl", "done", 1),
        ("scores/p1.jsonl", "done", 1), ("scores/p2.jsonl", "done", 1)]
    out = m.root
    for name in ("a", "b"):
        ref = single_command(["markers", "track", str(root / "vids" / f"{name}.avi"), "--rig",
                              str(root / "rig.yaml"), "--method", "planar"], tmp_path / "ref", f"{name}.jsonl")
        assert (out / "markers-track" / f"{name}.jsonl").read_bytes() == ref.read_bytes()
        assert _summary(out / "markers-track" / f"{name}.summary.json") == _summary(
            ref.with_name(f"{name}.summary.json"))
    for name in ("p1", "p2"):
        ref = single_command(["ergo", "score", str(root / "poses" / f"{name}.json"), "--load-kg", "5"],
                             tmp_path / "ref", f"{name}.jsonl")
        assert (out / "scores" / f"{name}.jsonl").read_bytes() == ref.read_bytes()
    assert sorted(p.name for p in (out / "markers-track").iterdir()) == [
        "a.csv", "a.jsonl", "a.jsonl.sitepose-task.json", "a.summary.json", "b.csv", "b.jsonl",
        "b.jsonl.sitepose-task.json", "b.summary.json"]
    rec = json.loads(record_path(out / "markers-track" / "a.jsonl").read_text())
    assert set(rec["outputs"]) == {"a.csv", "a.jsonl", "a.summary.json"} and rec["attempt"] == 1
    log = read_jsonl(out / "batch.jsonl")
    assert len(log) == 4 and all(r["error"] is None and r["clock"] == "epoch" for r in log)
    assert (out / "batch.csv").read_text().splitlines()[0].startswith("task,job,stage,input,output,state")

    # Rerun: nothing runs, nothing is rewritten.
    before = {p: p.read_bytes() for p in out.rglob("*.sitepose-task.json")}
    res = run_batch(m, workers=2)
    assert [r["state"] for r in res.rows] == ["skipped"] * 4
    assert {p: p.read_bytes() for p in out.rglob("*.sitepose-task.json")} == before

    # A changed input reruns that task only; a touched but unchanged one does not.
    p2 = root / "poses" / "p2.json"
    doc = json.loads(p2.read_text())
    p2.write_text(json.dumps({**doc, "poses": doc["poses"][:4]}))
    (root / "vids" / "a.avi").touch()
    res = run_batch(m, workers=2)
    assert {r["task"]: r["state"] for r in res.rows} == {
        "markers-track/a.jsonl": "skipped", "markers-track/b.jsonl": "skipped", "scores/p1.jsonl": "skipped",
        "scores/p2.jsonl": "done"}
    assert len(read_jsonl(out / "scores" / "p2.jsonl")) == 4

    # Status and report read the root.
    r = CliRunner().invoke(app, ["batch", "status", str(out)])
    assert r.exit_code == 0 and "1 done, 3 skipped, 0 failed, 0 pending" in r.output
    html, csv_path = write_report(out)
    rows = csv_path.read_text().splitlines()
    summary_a = json.loads((out / "markers-track" / "a.summary.json").read_text())
    for link, rate in summary_a["detection_rate"].items():
        assert any(f",detection_rate_{link},{rate}" in row and "/a.avi" in row for row in rows)
    p1 = read_jsonl(out / "scores" / "p1.jsonl")
    medium = sum(1 for q in p1 if q["reba"]["risk"] == "medium")
    assert any(row.endswith(f",reba_medium,{medium}") and "/p1.json" in row for row in rows)
    page = html.read_text()
    assert "markers-track (markers track)" in page
    assert "boom measured (%)" in page and "detection_rate_" not in page and "REBA medium (poses)" in page


def test_largest_inputs_start_first(site, tmp_path):
    """Longest-processing-time-first: the tasks start in decreasing input size, the plan's order on a tie."""
    root, _ = site
    m = tmp_path / "manifest.yaml"
    m.write_text(yaml.safe_dump({"out": str(tmp_path / "out"), "jobs": [
        {"stage": "ergo score", "name": "scores", "inputs": [str(root / "poses" / "*.json")]},
        {"stage": "markers track", "inputs": [str(root / "vids")],
         "options": {"rig": str(root / "rig.yaml"), "method": "planar"}}]}))
    started = []
    run_batch(load_manifest(m), workers=1, on_event=lambda kind, task, row: started.append(task.inputs)
              if kind == "start" else None)
    sizes = [sum(p.stat().st_size for p in map(Path, paths)) for paths in started]
    assert len(started) == 4 and sizes == sorted(sizes, reverse=True)
    assert {Path(p[0]).suffix for p in started[:2]} == {".avi"}     # the clips, planned last, start first
