"""kill -9 of the batch, twice, then a rerun: every task completed exactly once, no partial output under a final
name, no task process outliving the batch."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import yaml

from batch_inputs import poses_files, sitepose_processes, wait_for
from sitepose.batch.hashing import RECORD_SUFFIX
from sitepose.batch.manifest import load_manifest
from sitepose.batch.runner import run_batch
from sitepose.batch.status import summarise
from sitepose.batch.task import STAGING_PREFIX
from sitepose.io.results import read_jsonl

NAMES = ("p1", "p2", "p3", "p4")


def _start_batch(manifest: Path) -> subprocess.Popen:
    code = "import sys; from sitepose.cli.main import app; app(args=sys.argv[1:], prog_name='sitepose')"
    return subprocess.Popen([sys.executable, "-c", code, "batch", "run", str(manifest), "--jobs", "1", "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _staging(job_dir: Path) -> list[Path]:
    return [p for p in job_dir.glob(STAGING_PREFIX + "*")] if job_dir.is_dir() else []


def _records(job_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in job_dir.glob("*" + RECORD_SUFFIX)}


def _assert_no_partial_output(job_dir: Path) -> None:
    """Every file under a final name belongs to a complete task record (listed there, with its size)."""
    listed = {}
    for p in job_dir.glob("*" + RECORD_SUFFIX):
        listed.update(json.loads(p.read_text())["outputs"])
    for p in job_dir.iterdir():
        if p.name.startswith(STAGING_PREFIX) or p.name.endswith(RECORD_SUFFIX):
            continue
        assert p.name in listed and p.stat().st_size == listed[p.name], f"partial output {p}"


def _kill(proc: subprocess.Popen, root: Path) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    wait_for(lambda: not sitepose_processes(str(root)), 10)   # the task's process died with the batch


def test_kill_9_then_rerun_completes_every_task_once(tmp_path):
    poses_files(tmp_path / "poses", tuple((n, a) for n, a in zip(NAMES, ("squatting", "shoveling", "kneeling",
                                                                          "pushing"), strict=True)))
    mpath = tmp_path / "manifest.yaml"
    mpath.write_text(yaml.safe_dump({"out": "out", "jobs": [
        {"stage": "ergo score", "name": "scores", "inputs": ["poses"]}]}))
    job = tmp_path / "out" / "scores"
    log = tmp_path / "out" / "batch.jsonl"

    def done_lines():
        return [r for r in read_jsonl(log) if r["state"] == "done"] if log.exists() else []

    # Kill 1: while the first task runs, before anything is complete.
    proc = _start_batch(mpath)
    wait_for(lambda: _staging(job), 60)
    _kill(proc, tmp_path)
    _assert_no_partial_output(job)
    assert summarise(tmp_path / "out")[1] == {"scores": {"pending": len(NAMES)}}
    # Kill 2: after a task has completed, while the next one runs.
    first = len(done_lines())
    proc = _start_batch(mpath)
    wait_for(lambda: len(done_lines()) > first and _staging(job), 60)
    _kill(proc, tmp_path)
    _assert_no_partial_output(job)
    before = _records(job)
    assert 1 <= len(before) < len(NAMES)

    # The rerun: the complete tasks are skipped and untouched, the others run once; nothing staged is left.
    res = run_batch(load_manifest(mpath), workers=2)
    states = {r["task"]: r["state"] for r in res.rows}
    for name in NAMES:
        rec_name = f"{name}.jsonl{RECORD_SUFFIX}"
        assert states[f"scores/{name}.jsonl"] == ("skipped" if rec_name in before else "done")
    after = _records(job)
    assert len(after) == len(NAMES) and all(after[k] == v for k, v in before.items())
    _assert_no_partial_output(job)
    assert not _staging(job)
    done_per_task = {}
    for r in done_lines():
        done_per_task[r["task"]] = done_per_task.get(r["task"], 0) + 1
    assert all(n == 1 for n in done_per_task.values())   # never completed twice
    for name in NAMES:
        assert len(read_jsonl(job / f"{name}.jsonl")) == 8
