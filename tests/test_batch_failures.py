"""Failures are contained: a bad input fails alone, a killed worker is retried, a task over its time limit fails;
real VLP-16 data (tests/data/lidar, from tier4/nebula) goes through the batch as through the single command."""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from batch_inputs import poses_files, single_command, wait_for
from sitepose.batch.manifest import load_manifest
from sitepose.batch.runner import run_batch
from sitepose.cli.main import app
from sitepose.io.results import read_jsonl

REAL_PCD = Path(__file__).parent / "data" / "lidar" / "vlp16_nebula" / "1673400472138016708.pcd"


def _without_timing(doc):
    for u in doc["updates"]:
        u.pop("timing_s", None)
    return doc


@pytest.fixture
def site(tmp_path):
    (tmp_path / "clouds").mkdir()
    shutil.copy(REAL_PCD, tmp_path / "clouds" / "vlp16.pcd")
    (tmp_path / "clouds" / "broken.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y\nDATA binary\n\x00\x01")
    poses_files(tmp_path / "poses")
    m = tmp_path / "manifest.yaml"
    m.write_text(yaml.safe_dump({"out": "out", "retries": 1, "jobs": [
        {"stage": "scan process", "inputs": ["clouds"]},
        {"stage": "ergo score", "name": "victim", "inputs": ["poses/p2.json"]},
        {"stage": "ergo score", "name": "slow", "inputs": ["poses/p1.json"], "timeout_s": 0.2},
    ]}))
    return tmp_path, load_manifest(m)


def test_failures_contained_and_worker_kill_retried(site, tmp_path):
    root, m = site
    killed = []

    def kill_first_victim(pid, staging):
        if "victim" in str(staging) and not killed:
            killed.append(pid)

            def later():   # mid-task: the child runs (its interpreter and imports), then dies by SIGKILL
                wait_for(lambda: Path(f"/proc/{pid}").exists(), 5)
                threading.Event().wait(0.3)
                os.kill(pid, signal.SIGKILL)
            threading.Thread(target=later, daemon=True).start()

    res = run_batch(m, workers=2, on_start=kill_first_victim)
    rows = {r["task"]: r for r in res.rows}
    assert len(killed) == 1 and res.failed == 2
    assert rows["victim/p2.jsonl"]["state"] == "done" and rows["victim/p2.jsonl"]["attempts"] == 2
    bad = rows["scan-process/broken.json"]
    assert bad["state"] == "failed" and bad["attempts"] == 1   # bad input (exit 2) is not retried
    assert bad["error"].startswith(str(root / "clouds" / "broken.pcd"))
    slow = rows["slow/p1.jsonl"]
    assert slow["state"] == "failed" and slow["attempts"] == 2 and slow["error"] == "time limit of 0.2 s exceeded"
    assert rows["scan-process/vlp16.json"]["state"] == "done"
    # No output under a failed task's final name, no staging left behind.
    assert sorted(p.name for p in (m.root / "scan-process").iterdir()) == ["vlp16.json",
                                                                          "vlp16.json.sitepose-task.json"]
    assert sorted(p.name for p in (m.root / "slow").iterdir()) == []
    # The outputs are the single commands'.
    ref = single_command(["scan", "process", str(root / "clouds" / "vlp16.pcd")], tmp_path / "ref", "vlp16.json")
    got = json.loads((m.root / "scan-process" / "vlp16.json").read_text())
    assert _without_timing(got) == _without_timing(json.loads(ref.read_text()))
    assert got["updates"][0]["n_points"] == 14831   # nebula's decoded cloud
    ref = single_command(["ergo", "score", str(root / "poses" / "p2.json")], tmp_path / "ref", "p2.jsonl")
    assert (m.root / "victim" / "p2.jsonl").read_bytes() == ref.read_bytes()

    # The CLI on the failed job alone: tried again, exit code 1, the failure in the status table.
    m2 = root / "slow.yaml"
    m2.write_text(yaml.safe_dump({"out": "out", "retries": 0, "jobs": [
        {"stage": "ergo score", "name": "slow", "inputs": ["poses/p1.json"], "timeout_s": 0.2}]}))
    r = CliRunner().invoke(app, ["batch", "run", str(m2), "--quiet"])
    assert r.exit_code == 1, r.output
    assert "1 tasks: 0 done, 0 already complete, 1 failed" in r.output
    log = read_jsonl(m.root / "batch.jsonl")
    assert len(log) == 5 and log[-1]["task"] == "slow/p1.jsonl" and log[-1]["attempts"] == 1
    r = CliRunner().invoke(app, ["batch", "status", str(m.root)])
    assert "failed slow/p1.jsonl after 1 attempt(s): time limit of 0.2 s exceeded" in r.output
