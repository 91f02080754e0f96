"""Writing results: output-path checks, atomic documents and a locked, flushed JSONL stream.

Files are created mode 0644 less the umask (readable by a colleague or a web server). Documents are written under
a temporary name in the same folder and renamed, so no partial document ever stands under its final name. A JSONL
stream holds an exclusive lock (``flock``) while it is written, so a second run on the same path refuses with one
line instead of interleaving records. Write failures (disk full, read-only, permission) are
:class:`~sitepose.errors.OutputError` (exit code 1), naming the file.
"""

from __future__ import annotations

import errno
import json
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from sitepose.core.poses import jsonable
from sitepose.errors import OutputError

__all__ = ["JsonlWriter", "RewriteThrottle", "check_output_dir", "check_output_parent", "check_output_path",
           "companion_path", "read_jsonl", "write_bytes_atomic", "write_json_atomic", "write_text_atomic"]

STDOUT = "-"


def companion_path(out: str | Path, ext: str, own: tuple[str, ...] = (".jsonl",)) -> Path:
    """The file written beside ``out`` with the extension ``ext``: ``out``'s own extension (one of ``own``)
    replaced, any other name kept whole (``a.jsonl`` -> ``a.csv``; ``run.2026`` -> ``run.2026.csv``, not
    ``run.csv``, which ``run.2027`` would overwrite)."""
    out = Path(out)
    stem = out.name[:-len(out.suffix)] if out.suffix.lower() in own else out.name
    return out.with_name(stem + ext)


def _umask() -> int:
    # os.umask can only be read by setting it; restore at once (single call site, no threads write here).
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _existing_ancestor(path: Path) -> Path:
    p = path.parent
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_parent(path: Path, shown: str) -> None:
    anc = _existing_ancestor(path)
    if not anc.is_dir():
        raise OutputError(f"{shown}: cannot write: {anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputError(f"{shown}: cannot write: folder {anc} is not writable")
    try:
        st = os.statvfs(anc)
    except (AttributeError, OSError):
        st = None
    if st is not None and st.f_flag & os.ST_RDONLY:
        raise OutputError(f"{shown}: cannot write: {anc} is on a read-only file system")
    # Permission bits do not bind root, and some file systems refuse new files whatever the bits say (/proc,
    # sysfs, a full quota): try, with a probe file removed at once.
    try:
        fd, probe = tempfile.mkstemp(prefix=".sitepose-probe-", dir=anc)
    except OSError as exc:
        raise OutputError(f"{shown}: cannot write in {anc}: {_why(exc)}") from None
    os.close(fd)
    os.unlink(probe)


def check_output_parent(path: str | Path | None, what: str = "output") -> Path | None:
    """The part of the output check that holds for a file and a folder alike: no file in the way of the parent
    folders, the nearest existing one writable and not read-only, ``path`` itself writable if it exists."""
    if path is None or str(path) == STDOUT:
        return None if path is None else Path(STDOUT)
    path = Path(path)
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{path}: cannot write the {what}: not writable")
    _check_parent(path, str(path))
    return path


def check_output_path(path: str | Path | None, what: str = "output") -> Path | None:
    """Check, before work starts, that a file can be written at ``path``; OutputError (exit 1) names it.

    The parent folders need not exist yet but must be creatable (no file in the way, writable, not read-only);
    ``path`` itself must not be a folder. ``-`` (standard output) and ``None`` pass unchanged.
    """
    if path is None or str(path) == STDOUT:
        return path if path is None else Path(STDOUT)
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: cannot write the {what}: is a folder, expected a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{path}: cannot write the {what}: file is not writable")
    _check_parent(path, str(path))
    return path


def check_output_dir(path: str | Path | None, what: str = "output folder") -> Path | None:
    """Like :func:`check_output_path` for a folder that will be created (or filled) at ``path``."""
    if path is None:
        return None
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: cannot write the {what}: is a file, expected a folder")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise OutputError(f"{path}: cannot write the {what}: folder is not writable")
        return path
    _check_parent(path, str(path))
    return path


def _mkdir_parent(path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot create folder {path.parent}: {_why(exc)}") from None


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename: readers see the old or the new file.

    The file is mode 0644 less the umask; on any failure the temporary is removed and OutputError names ``path``.
    """
    path = Path(path)
    _mkdir_parent(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {_why(exc)}") from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write: {_why(exc)}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """:func:`write_bytes_atomic` for UTF-8 text."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | Path, obj, indent: int | None = 1) -> Path:
    """Atomically write ``obj`` as JSON; NaN and infinities become null."""
    return write_text_atomic(path, json.dumps(jsonable(obj), indent=indent, allow_nan=False) + "\n")


class JsonlWriter:
    """Append one JSON object a line, flushed (and synced) after each, so a crash keeps every line written.

    The file is locked (``fcntl.flock``, exclusive) from open to close: a second writer on the same path gets
    OutputError at once, and the file is truncated only after the lock is held, so a refused run leaves the
    other run's records untouched. ``path`` ``-`` writes to standard output (no lock, no sync).
    """

    def __init__(self, path: str | Path, *, append: bool = False, fsync: bool = True) -> None:
        self.count = 0
        self._fsync = fsync
        self._failed = False
        if str(path) == STDOUT:
            self.path = Path(STDOUT)
            self._fh = sys.stdout
            self._own = False
            self._fsync = False
            return
        self.path = Path(path)
        if self.path.is_dir():
            raise OutputError(f"{self.path}: cannot write: is a folder, expected a file name")
        _mkdir_parent(self.path)
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else 0), 0o666)
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot write: {_why(exc)}") from None
        try:
            import fcntl

            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise OutputError(f"{self.path}: is being written by another run (locked); "
                                      "choose another --out or wait for it to finish") from None
                raise
            if not append:
                os.ftruncate(fd, 0)
            self._fh = os.fdopen(fd, "a" if append else "w", encoding="utf-8")
        except OutputError:
            os.close(fd)
            raise
        except OSError as exc:
            os.close(fd)
            raise OutputError(f"{self.path}: cannot write: {_why(exc)}") from None
        self._own = True

    def write(self, record) -> None:
        """Write one record as a line and flush it; OutputError (the file named) when the disk refuses."""
        line = json.dumps(jsonable(record), allow_nan=False) + "\n"
        try:
            self._fh.write(line)
            self._fh.flush()
            if self._fsync:
                os.fsync(self._fh.fileno())
        except OSError as exc:
            self._failed = True
            raise OutputError(f"{self.path}: cannot write record {self.count + 1}: {_why(exc)} "
                              f"({self.count} records written before it are intact)") from None
        self.count += 1

    def close(self) -> None:
        """Close the file (which releases the lock); standard output is flushed, not closed."""
        if not self._own:
            try:
                self._fh.flush()
            except (OSError, ValueError):
                pass
            return
        if not self._fh.closed:
            try:
                self._fh.close()
            except OSError as exc:
                if self._failed:  # already reported by write(); the unwritten buffer is dropped
                    return
                raise OutputError(f"{self.path}: cannot write: {_why(exc)}") from None

    def __enter__(self) -> JsonlWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_jsonl(path: str | Path) -> list[dict]:
    """Every complete line of a JSONL file (a torn last line, from a crash, is skipped)."""
    out = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                break
    return out


@dataclass
class RewriteThrottle:
    """When a growing document rewritten after each record is due for its next rewrite: every record while
    rewriting is cheap, and at most ``share`` of the wall time once it is not (a long stream's rewrites would
    otherwise grow with the square of its length). Times in seconds of any monotonic clock."""

    share: float = 0.2
    next_s: float = float("-inf")

    def due(self, now_s: float) -> bool:
        return now_s >= self.next_s

    def wrote(self, start_s: float, end_s: float) -> None:
        """Record a rewrite that ran from ``start_s`` to ``end_s``."""
        self.next_s = end_s + (end_s - start_s) * (1 - self.share) / self.share
