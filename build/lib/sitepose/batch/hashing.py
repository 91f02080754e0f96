"""Content hashes of a task (inputs, option files, arguments, sitepose version) and the record beside its output.

A task is complete when ``<output>.sitepose-task.json`` exists, holds the task's current key, and every output
file it lists is there with its recorded size. The record is written last, after the outputs are in place.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from sitepose import __version__

__all__ = ["RECORD_SUFFIX", "fingerprint", "is_complete", "read_record", "record_path", "task_key"]

RECORD_SUFFIX = ".sitepose-task.json"
_CHUNK = 1 << 20


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(_CHUNK):
            h.update(block)
    return h.hexdigest()


def _file_print(path: Path, known: dict | None) -> dict:
    st = path.stat()
    k = (known or {}).get(str(path))
    if k and k.get("size") == st.st_size and k.get("mtime_ns") == st.st_mtime_ns and k.get("sha256"):
        return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": k["sha256"]}  # unchanged: no re-read
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": _sha256(path)}


def fingerprint(paths, known: dict | None = None) -> dict[str, dict]:
    """Size, mtime and SHA-256 of every file among ``paths`` (a folder: every file under it, recursively).

    ``known`` (a previous fingerprint) saves re-reading a file whose size and mtime are unchanged; the key uses
    only the SHA-256, so a file touched but unchanged still matches.
    """
    out: dict[str, dict] = {}
    for p in map(Path, paths):
        files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
        for f in files:
            out[str(f)] = _file_print(f, known)
    return out


def task_key(task, prints: dict[str, dict]) -> str:
    """The task's content hash: stage, arguments, output name, input contents and the sitepose version."""
    doc = {"sitepose": __version__, "stage": task.stage, "args": list(task.args), "out": task.out_name,
           "files": {k: v["sha256"] for k, v in sorted(prints.items())}}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def record_path(output: Path) -> Path:
    return output.with_name(output.name + RECORD_SUFFIX)


def read_record(output: Path) -> dict | None:
    try:
        return json.loads(record_path(output).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def outputs_present(rec: dict, out_dir: Path) -> bool:
    """Every output file the record lists is there with its size."""
    for rel, size in rec.get("outputs", {}).items():
        try:
            if os.stat(out_dir / rel).st_size != size:
                return False
        except OSError:
            return False
    return bool(rec.get("outputs"))


def is_complete(task, force: bool = False) -> tuple[bool, str, dict]:
    """(complete, key, fingerprints): complete when the recorded key equals the current one and the outputs
    are all there."""
    rec = None if force else read_record(task.output)
    prints = fingerprint([*task.inputs, *task.option_files], (rec or {}).get("files"))
    key = task_key(task, prints)
    done = rec is not None and rec.get("key") == key and outputs_present(rec, Path(task.out_dir))
    return done, key, prints
