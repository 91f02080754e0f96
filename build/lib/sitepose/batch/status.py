"""The status table ``ROOT/batch.jsonl`` (one line per finished task, appended) and the plan ``batch.plan.json``."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from sitepose.errors import InputError
from sitepose.io.results import read_jsonl, write_text_atomic

__all__ = ["COLUMNS", "latest_states", "load_plan", "summarise", "write_csv"]

STATUS_NAME = "batch.jsonl"
PLAN_NAME = "batch.plan.json"
COLUMNS = ("task", "job", "stage", "input", "output", "state", "attempts", "duration_s", "error", "run_id", "t_s",
           "clock")


def load_plan(root: Path) -> list[dict]:
    import json

    path = Path(root) / PLAN_NAME
    if not path.is_file():
        raise InputError(f"{root}: not a batch output root (no {PLAN_NAME}; run `sitepose batch run` first)")
    try:
        return json.loads(path.read_text(encoding="utf-8"))["tasks"]
    except (ValueError, KeyError) as exc:
        raise InputError(f"{path}: tasks: unreadable plan ({exc})") from None


def latest_states(root: Path) -> dict[str, dict]:
    """Task id -> its last line in ``batch.jsonl`` (a later run's line replaces an earlier one)."""
    path = Path(root) / STATUS_NAME
    out: dict[str, dict] = {}
    if path.is_file():
        for rec in read_jsonl(path):
            if "task" in rec:
                out[rec["task"]] = rec
    return out


def summarise(root: Path) -> tuple[list[dict], dict[str, dict[str, int]]]:
    """Every planned task's latest row (``pending`` when no run finished it) and counts per job and state."""
    states = latest_states(root)
    rows, counts = [], {}
    for t in load_plan(root):
        r = states.get(t["task_id"]) or {"task": t["task_id"], "job": t["job"], "stage": t["stage"],
                                         "input": t["inputs"][0], "output": str(Path(t["out_dir"]) / t["out_name"]),
                                         "state": "pending", "attempts": 0, "duration_s": None, "error": None}
        rows.append(r)
        c = counts.setdefault(r["job"], {})
        c[r["state"]] = c.get(r["state"], 0) + 1
    return rows, counts


def _cell(v) -> str:
    if v is None:
        return ""
    return " ".join(v) if isinstance(v, list) else str(v)


def write_csv(path: Path, rows: list[dict], columns=COLUMNS) -> Path:
    """A table as CSV (empty cells for null), written atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    return write_text_atomic(path, buf.getvalue())
