"""The task function both engines run: the stage's own ``sitepose`` command in a child process.

The command writes into a staging folder beside the final output, under the final names (so its files are the
single command's, byte for byte where the command is deterministic); on success each file is moved into place
(``os.replace``, atomic on one file system) and the task record is written last. A kill at any point leaves the
final names holding either nothing, the previous complete output, or the new complete output.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

from sitepose import __version__
from sitepose.batch.hashing import record_path
from sitepose.io.results import write_json_atomic

__all__ = ["STAGING_PREFIX", "run_task"]

STAGING_PREFIX = ".sitepose-staging-"


def _error_line(stderr: str, rc: int) -> str:
    if rc < 0:
        try:
            name = signal.Signals(-rc).name
        except ValueError:
            name = str(-rc)
        return f"the task's process was killed by {name}"
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
    errs = [ln for ln in lines if ln.startswith("error:")]
    if errs:
        return errs[-1][len("error:"):].strip()
    return (lines[-1] if lines else "no message") + f" (exit code {rc})"


def _move_into_place(staging: Path, out_dir: Path) -> dict[str, int]:
    """Move every entry of ``staging`` to ``out_dir``; return output file (relative to out_dir) -> size."""
    sizes: dict[str, int] = {}
    for entry in sorted(staging.iterdir()):
        final = out_dir / entry.name
        if entry.is_dir():
            for f in sorted(entry.rglob("*")):
                if f.is_file():
                    sizes[str(Path(entry.name) / f.relative_to(entry))] = f.stat().st_size
            if final.exists():  # a folder cannot replace a folder atomically: swap it out, then drop it
                old = out_dir / f"{STAGING_PREFIX}old-{uuid.uuid4().hex[:8]}"
                os.replace(final, old)
                os.replace(entry, final)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(entry, final)
        else:
            sizes[entry.name] = entry.stat().st_size
            os.replace(entry, final)
    return sizes


def run_task(spec: dict, on_start=None) -> dict:
    """Run one task; return ``{ok, error, duration_s, outputs, pid, retry}``. Never raises for a failing command.

    ``retry`` is False when the command refused its input (exit code 2): a retry would fail the same way. A crash
    (killed by a signal), an environment failure (exit 1) or the time limit leave it True.

    ``on_start(pid, staging)`` is called once the child process runs (local engine only: for tests and tools).
    """
    t0 = time.perf_counter()
    if spec.get("sitepose", __version__) != __version__:   # a cluster worker with another release
        return {"ok": False, "retry": False, "duration_s": 0.0, "outputs": {}, "pid": None,
                "error": f"the worker has sitepose {__version__}, the batch {spec['sitepose']}; install the same "
                         f"release on every worker"}
    out_dir = Path(spec["out_dir"])
    out_dir.mkdir(parents=True, exist_ok=True)
    staging = out_dir / f"{STAGING_PREFIX}{spec['out_name']}-{uuid.uuid4().hex[:8]}"
    staging.mkdir()
    cmd = [sys.executable, "-m", "sitepose.cli.batch", *spec["args"], "--out", spec["out_name"]]
    env = {**os.environ, "SITEPOSE_BATCH_PARENT": str(os.getpid()), "COLUMNS": "100"}
    env.setdefault("OMP_NUM_THREADS", "1")
    result = {"ok": False, "error": None, "duration_s": None, "outputs": {}, "pid": None, "retry": True}
    try:
        proc = subprocess.Popen(cmd, cwd=staging, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, errors="replace", start_new_session=True)
        result["pid"] = proc.pid
        if on_start is not None:
            on_start(proc.pid, staging)
        try:
            _, stderr = proc.communicate(timeout=spec.get("timeout_s"))
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            result["error"] = f"time limit of {spec['timeout_s']:g} s exceeded"
            result["duration_s"] = round(time.perf_counter() - t0, 3)
            return result
        finally:
            if proc.poll() is None:   # an exception here (e.g. KeyboardInterrupt): take the child down too
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        result["duration_s"] = round(time.perf_counter() - t0, 3)
        if proc.returncode != 0:
            result["error"] = _error_line(stderr, proc.returncode)
            result["retry"] = proc.returncode != 2   # exit 2 is bad input: the same again would fail the same
            return result
        if not any(staging.iterdir()):
            result["error"] = "the command succeeded but wrote no output"
            return result
        record_path(out_dir / spec["out_name"]).unlink(missing_ok=True)   # a kill mid-move: no record, a rerun
        sizes = _move_into_place(staging, out_dir)
        result["duration_s"] = round(time.perf_counter() - t0, 3)
        write_json_atomic(record_path(out_dir / spec["out_name"]), {
            "key": spec["key"], "task": spec["task_id"], "stage": spec["stage"], "args": spec["args"],
            "inputs": spec["inputs"], "files": spec["files"], "outputs": sizes, "sitepose": __version__,
            "run_id": spec["run_id"], "attempt": spec["attempt"], "duration_s": result["duration_s"],
            "t_s": time.time(), "clock": "epoch"})
        result.update(ok=True, outputs=sizes)
        return result
    finally:
        shutil.rmtree(staging, ignore_errors=True)
