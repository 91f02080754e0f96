"""``sitepose batch``: run a manifest of jobs (resumable, retried, local processes or Ray), its status and report.

Run as ``python -m sitepose.cli.batch ARGS`` it is the whole ``sitepose`` command in a batch task's process, one
that dies with its parent (Linux ``PR_SET_PDEATHSIG``): a killed batch or worker leaves no task running that could
later move an output into place behind a rerun's back.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import typer

from sitepose.batch.stages import register_commands
from sitepose.cli._common import console, err_console, new_app, renamed_options, verbosity

app = new_app("sitepose batch")


def _command_of(words: tuple[str, ...]):
    """The click command ``sitepose WORDS``, or None where this sitepose lacks it."""
    from sitepose.cli.main import app as root

    cmd = typer.main.get_command(root)
    for word in words:
        cmd = getattr(cmd, "commands", {}).get(word)
        if cmd is None:
            return None
    return cmd


register_commands(_command_of)


def _progress_events():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                   console=err_console)
    state = {"done": 0, "failed": 0, "running": 0, "skipped": 0, "id": None}

    def describe() -> str:
        return f"done {state['done']}  running {state['running']}  failed {state['failed']}  " \
               f"skipped {state['skipped']}"

    def on_event(kind, task, row):
        if kind == "planned":
            state["skipped"] = row["skipped"]
            state["id"] = bar.add_task(describe(), total=row["total"], completed=row["skipped"], rate="")
            return
        if kind == "start":
            state["running"] += 1
        elif kind == "done":
            state["running"] -= 1
            state["done" if row["state"] == "done" else "failed"] += 1
            elapsed = bar.tasks[0].elapsed or 0.0
            n = state["done"] + state["failed"]
            rate = f"{n / elapsed * 60:.1f} tasks/min" if elapsed > 0 else ""
            bar.update(state["id"], advance=1, rate=rate)
            if row["state"] == "failed":
                err_console.print(f"[red]failed[/red] {row['task']}: {row['error']}")
        elif kind == "retry":
            err_console.print(f"retrying {task.task_id}")
        bar.update(state["id"], description=describe())

    return bar, on_event


@app.command("run")
@renamed_options(workers="jobs")
def run(manifest: Path = typer.Argument(..., help="Manifest YAML: out (the output root), jobs (stage, inputs, "
                                                  "options), retries, timeout_s."),
        force: bool = typer.Option(False, "--force", help="Rerun every task, complete or not."),
        jobs: int = typer.Option(2, "--jobs", min=1, help="Tasks at once (local processes, or the CPUs of "
                                                           "a local Ray runtime)."),
        ray: str = typer.Option(None, "--ray", help="Run on Ray: 'auto' for a local Ray runtime of --jobs "
                                                    "CPUs, or a cluster address (HOST:6379, ray://HOST:10001).")
        ) -> None:
    """Run every task of MANIFEST whose output is missing or stale; exit 1 if any task failed."""
    from sitepose.batch.engines import EngineError
    from sitepose.batch.manifest import load_manifest
    from sitepose.batch.runner import BatchLockedError, run_batch

    m = load_manifest(manifest)
    try:
        if verbosity() < 0:  # the shared --quiet: no progress display
            res = run_batch(m, force=force, workers=jobs, ray=ray)
        else:
            bar, on_event = _progress_events()
            with bar:
                res = run_batch(m, force=force, workers=jobs, ray=ray, on_event=on_event)
    except (BatchLockedError, EngineError) as exc:   # the environment, not the input: exit 1
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"{len(res.rows)} tasks: {res.count('done')} done, {res.count('skipped')} already complete, "
               f"{res.failed} failed, {res.wall_s:.1f} s on {res.engine} ({res.workers} workers) -> "
               f"{res.root / 'batch.jsonl'}")
    if res.failed:
        raise typer.Exit(1)


@app.command("status")
def status(root: Path = typer.Argument(..., help="The output root of a batch (its manifest's 'out').")) -> None:
    """Tasks per job and state (done, skipped, failed, pending), and the error of each failed task."""
    from rich.table import Table

    from sitepose.batch.status import summarise

    rows, counts = summarise(root)
    states = ("done", "skipped", "failed", "pending")
    t = Table(title=f"batch {root}")
    t.add_column("job")
    for s in states:
        t.add_column(s, justify="right")
    for job, c in counts.items():
        t.add_row(job, *(str(c.get(s, 0)) for s in states))
    console.print(t)
    for r in rows:
        if r["state"] == "failed":
            typer.echo(f"failed {r['task']} after {r['attempts']} attempt(s): {r['error']}")
    total = {s: sum(c.get(s, 0) for c in counts.values()) for s in states}
    typer.echo(", ".join(f"{v} {k}" for k, v in total.items()))


@app.command("report")
def report(root: Path = typer.Argument(..., help="The output root of a batch."),
           out: Path = typer.Option(None, "--out", help="HTML file (default ROOT/report.html); the CSV beside it.")
           ) -> None:
    """Per stage and input, the headline figures of each output: HTML and CSV."""
    from sitepose.batch.report import write_report

    html, csv = write_report(root, out)
    typer.echo(f"report: {html} and {csv}")


def _die_with_parent() -> None:
    parent = os.environ.get("SITEPOSE_BATCH_PARENT")
    if not parent or not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(parent):  # the parent died before prctl took hold
        os._exit(1)


if __name__ == "__main__":
    _die_with_parent()
    from sitepose.cli.main import app as _sitepose

    _sitepose(args=sys.argv[1:], prog_name="sitepose")
