"""Following the files the stages write, as they grow: JSONL streams, rewritten JSON documents, and folders of
clouds or overlay images (the newest file wins). Each ``poll()`` returns what is new since the last one."""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["FolderFollower", "JsonDocFollower", "JsonlFollower", "follower_for"]

CLOUD_SUFFIXES = (".ply", ".pcd", ".npy", ".las", ".laz")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


class JsonlFollower:
    """New complete lines of a JSONL file; a torn last line waits for its newline; a truncated (rewritten) file
    starts over. A malformed complete line is reported in ``errors`` and skipped (the stream goes on)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._offset = 0
        self._ino = None
        self._buf = b""
        self.errors: list[str] = []
        self.lineno = 0

    def poll(self) -> list[dict]:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return []
        if st.st_ino != self._ino or st.st_size < self._offset:
            self._ino, self._offset, self._buf, self.lineno = st.st_ino, 0, b"", 0
        if st.st_size == self._offset:
            return []
        with open(self.path, "rb") as fh:
            fh.seek(self._offset)
            chunk = fh.read(st.st_size - self._offset)
        self._offset += len(chunk)
        data = self._buf + chunk
        lines = data.split(b"\n")
        self._buf = lines.pop()
        out = []
        for line in lines:
            self.lineno += 1
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except (json.JSONDecodeError, UnicodeDecodeError):
                self.errors.append(f"{self.path}: line {self.lineno}: not valid JSON (skipped)")
                continue
            if isinstance(rec, dict):
                out.append(rec)
            else:
                self.errors.append(f"{self.path}: line {self.lineno}: not a JSON object (skipped)")
        return out


class JsonDocFollower:
    """A JSON document rewritten atomically as it grows (``scan process --out X.json``: ``{"updates": [...]}``):
    re-read when its size or time changes; the updates beyond those already seen are new."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._stamp = None
        self._seen = 0
        self.errors: list[str] = []

    def poll(self) -> list[dict]:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return []
        stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
        if stamp == self._stamp:
            return []
        self._stamp = stamp
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
            self.errors.append(f"{self.path}: cannot read ({type(exc).__name__}); waiting for the next write")
            return []
        recs = doc.get("updates") if isinstance(doc, dict) and isinstance(doc.get("updates"), list) else \
            doc if isinstance(doc, list) else [doc]
        if len(recs) < self._seen:
            self._seen = 0
        new = [r for r in recs[self._seen:] if isinstance(r, dict)]
        self._seen = len(recs)
        return new


class FolderFollower:
    """The newest complete file (by name, then time) with one of ``suffixes`` in a folder; temporary files of an
    atomic writer (a leading dot) are ignored. ``poll()`` gives ``[path]`` when it changed, else ``[]``."""

    def __init__(self, folder: str | Path, suffixes: tuple[str, ...]) -> None:
        self.folder = Path(folder)
        self.suffixes = suffixes
        self._last = None
        self.errors: list[str] = []

    def newest(self) -> Path | None:
        try:
            names = [e for e in os.scandir(self.folder) if e.is_file() and not e.name.startswith(".")
                     and e.name.lower().endswith(self.suffixes)]
        except FileNotFoundError:
            return None
        if not names:
            return None
        e = max(names, key=lambda e: (e.name, e.stat().st_mtime_ns))
        return Path(e.path)

    def poll(self) -> list[Path]:
        p = self.newest()
        if p is None:
            return []
        stamp = (p.name, p.stat().st_mtime_ns)
        if stamp == self._last:
            return []
        self._last = stamp
        return [p]


def follower_for(path: str | Path):
    """The follower of an output: a folder (clouds or images), a ``.json`` document or a JSONL stream."""
    p = Path(path)
    if p.is_dir():
        has_images = any(f.suffix.lower() in IMAGE_SUFFIXES for f in p.iterdir())
        return FolderFollower(p, IMAGE_SUFFIXES if has_images else CLOUD_SUFFIXES)
    if p.suffix.lower() == ".json":
        return JsonDocFollower(p)
    return JsonlFollower(p)
