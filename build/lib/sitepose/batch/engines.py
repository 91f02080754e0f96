"""One executor interface, two engines: local worker processes (default) and Ray.

Both run :func:`sitepose.batch.task.run_task` on a task's spec (paths, never data: a worker reads the inputs from
a path it shares with the scheduler). An engine reports a task whose worker died as a failed attempt.
"""

from __future__ import annotations

import concurrent.futures as cf
from typing import Protocol

from sitepose.batch.task import run_task
from sitepose.errors import SiteposeError

__all__ = ["Engine", "EngineError", "LocalEngine", "RayEngine", "make_engine"]


class EngineError(SiteposeError):
    """The engine cannot start (a Ray cluster that does not answer): the environment, exit code 1."""


class Engine(Protocol):
    """Submit task specs, wait for some to finish, collect each one's result dict."""

    name: str
    workers: int

    def submit(self, spec: dict): ...

    def wait(self, handles: list, timeout_s: float) -> list: ...

    def result(self, handle) -> dict: ...

    def close(self) -> None: ...


class LocalEngine:
    """``workers`` tasks at once, each a child process started from a thread of this process."""

    name = "local"

    def __init__(self, workers: int = 2, on_start=None) -> None:
        self.workers = max(1, int(workers))
        self._pool = cf.ThreadPoolExecutor(self.workers, thread_name_prefix="sitepose-batch")
        self._user_on_start = on_start
        self._pids: set[int] = set()

    def _on_start(self, pid: int, staging) -> None:
        self._pids.add(pid)
        if self._user_on_start is not None:
            self._user_on_start(pid, staging)

    def submit(self, spec: dict):
        return self._pool.submit(run_task, spec, self._on_start)

    def wait(self, handles: list, timeout_s: float) -> list:
        done, _ = cf.wait(handles, timeout=timeout_s, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle) -> dict:
        try:
            res = handle.result()
            self._pids.discard(res.get("pid"))
            return res
        except Exception as exc:  # the task function itself failed (e.g. the output folder cannot be written)
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "duration_s": None, "outputs": {}}

    def close(self) -> None:
        """Stop: queued tasks are dropped, running ones killed (a normal end has none left)."""
        import os
        import signal

        self._pool.shutdown(wait=False, cancel_futures=True)
        for pid in self._pids:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self._pool.shutdown(wait=True)


class RayEngine:
    """Tasks as Ray remote calls of one CPU each: ``address=None`` starts a local runtime of ``workers`` CPUs,
    otherwise it joins the cluster at ``address`` (``HOST:6379`` from a node of it, ``ray://HOST:10001`` as a
    client)."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int = 2) -> None:
        try:
            import ray
        except ImportError:
            from sitepose.errors import InputError

            raise InputError("--ray: Ray is not installed; pip install 'sitepose[ray]'") from None
        self._ray = ray
        self._own = not ray.is_initialized()
        if self._own:
            kw = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
            try:
                if address is None:
                    ray.init(num_cpus=max(1, int(workers)), **kw)
                else:
                    ray.init(address=address, **kw)
            except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ValueError, ... by cause
                where = address or "a local runtime"
                raise EngineError(f"--ray: cannot start Ray on {where}: {' '.join(str(exc).split())[:300]}") from None
        self.workers = int(ray.cluster_resources().get("CPU", workers))
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_task)

    def submit(self, spec: dict):
        return self._remote.remote(spec)

    def wait(self, handles: list, timeout_s: float) -> list:
        done, _ = self._ray.wait(handles, num_returns=1, timeout=timeout_s)
        return done

    def result(self, handle) -> dict:
        try:
            return self._ray.get(handle)
        except self._ray.exceptions.RayError as exc:  # the worker died, the node left, ...
            msg = " ".join(str(exc).split())[:300]
            return {"ok": False, "error": f"Ray: {type(exc).__name__}: {msg}", "duration_s": None, "outputs": {}}

    def close(self) -> None:
        if self._own:
            self._ray.shutdown()


def make_engine(ray: str | None, workers: int, on_start=None) -> Engine:
    """``ray``: None for local processes; ``"auto"`` for a local Ray runtime; else a Ray cluster address."""
    if ray is None:
        return LocalEngine(workers, on_start)
    return RayEngine(None if ray == "auto" else ray, workers)
