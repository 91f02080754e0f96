"""Run a manifest: lock the root, plan, skip complete tasks, run the rest with retries, log each as it finishes."""

from __future__ import annotations

import fcntl
import os
import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from sitepose import __version__
from sitepose.batch.engines import make_engine
from sitepose.batch.hashing import is_complete
from sitepose.batch.manifest import Manifest
from sitepose.batch.plan import Task, plan_tasks
from sitepose.batch.status import PLAN_NAME, STATUS_NAME, latest_states, write_csv
from sitepose.batch.task import STAGING_PREFIX
from sitepose.errors import SiteposeError
from sitepose.io.results import JsonlWriter, write_json_atomic

__all__ = ["BatchLockedError", "BatchResult", "run_batch"]


class BatchLockedError(SiteposeError):
    """Another batch holds the output root (exit code 1: the environment, not the input)."""


@dataclass
class BatchResult:
    root: Path
    rows: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    engine: str = "local"
    workers: int = 1
    engine_start_s: float = 0.0

    def count(self, state: str) -> int:
        return sum(1 for r in self.rows if r["state"] == state)

    @property
    def failed(self) -> int:
        return self.count("failed")


class _Lock:
    """An exclusive lock on ``ROOT/.sitepose-batch.lock``, released by the kernel if this process dies."""

    def __init__(self, root: Path) -> None:
        root.mkdir(parents=True, exist_ok=True)
        self.path = root / ".sitepose-batch.lock"
        self._fh = open(self.path, "a+")
        try:
            fcntl.flock(self._fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._fh.close()
            raise BatchLockedError(f"{root}: another batch is running on this output root") from None
        self._fh.seek(0)
        self._fh.truncate()
        self._fh.write(f"{os.getpid()}\n")
        self._fh.flush()

    def release(self) -> None:
        self._fh.close()


def _clean_staging(tasks: list[Task]) -> int:
    """Remove staging folders a killed run left (they never hold a final name)."""
    n = 0
    for d in sorted({t.out_dir for t in tasks}):
        p = Path(d)
        if p.is_dir():
            for entry in p.iterdir():
                if entry.name.startswith(STAGING_PREFIX):
                    shutil.rmtree(entry, ignore_errors=True) if entry.is_dir() else entry.unlink(missing_ok=True)
                    n += 1
    return n


def _row(task: Task, state: str, attempts: int, duration_s, error, run_id: str) -> dict:
    return {"task": task.task_id, "job": task.job, "stage": task.stage,
            "input": task.inputs[0] if len(task.inputs) == 1 else list(task.inputs), "output": str(task.output),
            "state": state, "attempts": attempts, "duration_s": duration_s, "error": error, "run_id": run_id,
            "t_s": time.time(), "clock": "epoch"}


def run_batch(manifest: Manifest, *, force: bool = False, workers: int = 2, ray: str | None = None,
              on_start=None, on_event=None) -> BatchResult:
    """Run every task of ``manifest`` that is not complete; return the rows written to ``batch.jsonl``.

    ``on_event(kind, task, row_or_none)`` is told of ``planned`` (task None, row {total, skipped}), ``start``,
    ``retry`` and ``done`` (the progress display); ``on_start(pid, staging)`` (local engine) of each child process.
    """
    t_all = time.perf_counter()
    tasks = plan_tasks(manifest)
    root = manifest.root
    lock = _Lock(root)
    run_id = time.strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:6]
    result = BatchResult(root)
    emit = on_event or (lambda *a: None)
    try:
        _clean_staging(tasks)
        write_json_atomic(root / PLAN_NAME, {"manifest": str(manifest.path), "run_id": run_id,
                                             "tasks": [t.to_dict() for t in tasks]})
        with JsonlWriter(root / STATUS_NAME, append=True) as log:
            todo: list[tuple[Task, dict]] = []
            for t in tasks:
                done, key, prints = is_complete(t, force)
                if done:
                    row = _row(t, "skipped", 0, 0.0, None, run_id)
                    log.write(row)
                    result.rows.append(row)
                else:
                    spec = {**t.to_dict(), "key": key, "files": prints, "run_id": run_id, "attempt": 0,
                            "sitepose": __version__}
                    todo.append((t, spec))
            emit("planned", None, {"total": len(tasks), "skipped": len(result.rows)})
            if todo:
                t0 = time.perf_counter()
                engine = make_engine(ray, workers, on_start)
                result.engine_start_s = time.perf_counter() - t0
                _execute(todo, engine, log, result, run_id, emit)
        states = latest_states(root)
        write_csv(root / "batch.csv", [states[t.task_id] for t in tasks if t.task_id in states])
    finally:
        lock.release()
    result.wall_s = time.perf_counter() - t_all
    return result


def start_order(todo: list[tuple[Task, dict]]) -> list[tuple[Task, dict]]:
    """The tasks to start, largest input first (bytes, the plan's order on a tie): longest-processing-time-first,
    so a long clip planned last does not run alone while the other workers wait at the end."""
    return sorted(todo, key=lambda ts: -sum(f.get("size", 0) for f in ts[1].get("files", {}).values()))


def _execute(todo, engine, log: JsonlWriter, result: BatchResult, run_id: str, emit) -> None:
    result.engine, result.workers = engine.name, engine.workers
    running: dict = {}
    spent: dict[str, float] = {}   # seconds of run time over a task's attempts (not its time in the queue)

    def submit(task: Task, spec: dict) -> None:
        spec = {**spec, "attempt": spec["attempt"] + 1}
        running[engine.submit(spec)] = (task, spec)
        emit("start" if spec["attempt"] == 1 else "retry", task, None)

    try:
        for task, spec in start_order(todo):
            submit(task, spec)
        while running:
            for h in engine.wait(list(running), 0.5):
                task, spec = running.pop(h)
                res = engine.result(h)
                spent[task.task_id] = spent.get(task.task_id, 0.0) + (res.get("duration_s") or 0.0)
                if not res["ok"] and res.get("retry", True) and spec["attempt"] <= task.retries:
                    submit(task, spec)
                    continue
                dur = round(spent[task.task_id], 3)
                row = _row(task, "done" if res["ok"] else "failed", spec["attempt"], dur,
                           None if res["ok"] else res["error"], run_id)
                log.write(row)
                result.rows.append(row)
                emit("done", task, row)
    finally:
        engine.close()
