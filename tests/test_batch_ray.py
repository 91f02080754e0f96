"""The Ray engine (a local runtime of 2 CPUs): the same tasks, the same outputs; a Ray worker killed mid-task is
retried."""

from __future__ import annotations

import json
import os
import signal
import threading
from pathlib import Path

import pytest
import yaml

from batch_inputs import marker_clips, poses_files, single_command, sitepose_processes
from sitepose.batch.manifest import load_manifest
from sitepose.batch.runner import run_batch

pytest.importorskip("ray", reason="Ray is not installed here (pip install 'sitepose[ray]')")


@pytest.mark.slow
def test_ray_engine_outputs_and_worker_crash(tmp_path):
    rig = marker_clips(tmp_path / "vids", names=("a",))
    poses_files(tmp_path / "poses", (("p1", "squatting"), ("victim", "kneeling")))
    mpath = tmp_path / "manifest.yaml"
    mpath.write_text(yaml.safe_dump({"out": "out", "retries": 1, "jobs": [
        {"stage": "markers track", "inputs": ["vids"], "options": {"rig": rig.name}},
        {"stage": "ergo score", "name": "scores", "inputs": ["poses"]},
    ]}))
    killed, stop = [], threading.Event()

    def kill_victims_worker():
        """Kill the Ray worker process that runs the 'victim' task (the task's child then dies with it)."""
        while not stop.is_set() and not killed:
            for pid in sitepose_processes(str(tmp_path / "poses" / "victim.json")):
                try:
                    ppid = int(Path(f"/proc/{pid}/stat").read_text().split(") ")[-1].split()[1])
                    os.kill(ppid, signal.SIGKILL)
                except (OSError, ValueError):
                    continue
                killed.append(ppid)
                break
            stop.wait(0.05)

    t = threading.Thread(target=kill_victims_worker, daemon=True)
    t.start()
    try:
        res = run_batch(load_manifest(mpath), ray="auto", workers=2)
    finally:
        stop.set()
        t.join()
    assert res.engine == "ray" and res.workers == 2 and len(killed) == 1
    rows = {r["task"]: r for r in res.rows}
    assert rows["scores/victim.jsonl"]["state"] == "done" and rows["scores/victim.jsonl"]["attempts"] == 2
    assert all(r["state"] == "done" and r["error"] is None for r in res.rows) and len(rows) == 3
    out = tmp_path / "out"
    for name in ("p1", "victim"):
        ref = single_command(["ergo", "score", str(tmp_path / "poses" / f"{name}.json")], tmp_path / "ref",
                             f"{name}.jsonl")
        assert (out / "scores" / f"{name}.jsonl").read_bytes() == ref.read_bytes()
    ref = single_command(["markers", "track", str(tmp_path / "vids" / "a.avi"), "--rig", str(rig)],
                         tmp_path / "ref", "a.jsonl")
    assert (out / "markers-track" / "a.jsonl").read_bytes() == ref.read_bytes()
    got = json.loads((out / "markers-track" / "a.summary.json").read_text())
    want = json.loads(ref.with_name("a.summary.json").read_text())
    assert {k: v for k, v in got.items() if k != "frames_per_s"} == {
        k: v for k, v in want.items() if k != "frames_per_s"}
