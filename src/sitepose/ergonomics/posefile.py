"""The POSES file of the score contract: ``{"joints": [18 names], "poses": [{"frame", "person", "xyz_m"}]}``, and
the readers of what other stages write (``ergo video``'s ``poses.jsonl``, COCO-17 / Human3.6M / MediaPipe layouts)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitepose.core.skeleton import COCO17, H36M17, JOINTS, MEDIAPIPE33, from_coco17, from_h36m17, from_mediapipe33
from sitepose.errors import InputError

__all__ = ["PoseSet", "load_context_yaml", "load_poses", "poses_to_dict"]


@dataclass(frozen=True)
class PoseSet:
    """N poses: frame and person ids (N,), joints (N, 18, 3) m in :data:`JOINTS` order, z up, and extra fields."""

    frames: np.ndarray
    persons: np.ndarray
    joints_m: np.ndarray
    activities: tuple = ()
    t_s: np.ndarray | None = None   # (N,) seconds, NaN where the pose has no time
    clocks: tuple = ()              # the ``clock`` of each pose's ``t_s`` (contract v2), None where absent


def poses_to_dict(joints_m, frames=None, persons=None) -> dict:
    """The POSES JSON object of (N, 18, 3) joints."""
    j = np.asarray(joints_m, dtype=float)
    n = len(j)
    frames = np.arange(n) if frames is None else np.asarray(frames)
    persons = np.zeros(n, int) if persons is None else np.asarray(persons)
    return {"joints": list(JOINTS), "poses": [{"frame": int(f), "person": int(p), "xyz_m": np.round(x, 6).tolist()}
                                              for f, p, x in zip(frames, persons, j, strict=True)]}


_LAYOUTS = {"sitepose18": JOINTS, "coco17": COCO17, "h36m17": H36M17, "mediapipe33": MEDIAPIPE33}
_CONVERT = {"coco17": from_coco17, "h36m17": from_h36m17, "mediapipe33": from_mediapipe33}


def _layout(names, where: str) -> str:
    if not isinstance(names, list):
        raise InputError(f"{where}: 'joints' must be a list of joint names")
    for layout, ref in _LAYOUTS.items():
        if len(names) == len(ref) and set(names) == set(ref):
            return layout
    raise InputError(f"{where}: 'joints' must name the 18 sitepose joints {list(JOINTS)}, or the COCO-17, "
                     f"Human3.6M-17 or MediaPipe-33 layout; got {len(names)} names")


def _records(path: Path) -> tuple[list, list | None]:
    """(pose records, joint names or None) of a POSES JSON document or a JSONL stream (``ergo video``'s
    ``poses.jsonl``: one record per frame and person; records without ``xyz_m`` are frames with no pose)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        lines = [ln for ln in text.splitlines() if ln.strip()]
        if len(lines) < 2:
            raise InputError(f"{path}: not valid JSON ({exc})") from None
        recs = []
        for k, ln in enumerate(lines, 1):
            try:
                recs.append(json.loads(ln))
            except json.JSONDecodeError as exc2:
                raise InputError(f"{path}: line {k}: not valid JSON ({exc2})") from None
        return [r for r in recs if isinstance(r, dict) and "xyz_m" in r], None
    if isinstance(doc, dict) and "xyz_m" in doc:  # a one-line JSONL stream
        return [doc], None
    if not isinstance(doc, dict) or "poses" not in doc:
        raise InputError(f"{path}: expected an object with 'joints' and 'poses', or JSON lines with 'xyz_m'")
    return doc["poses"], doc.get("joints", list(JOINTS))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _int_field(p: dict, key: str, default: int, where: str) -> int:
    """``p[key]`` as an int (``default`` when absent); a string, null, fraction or bool is one InputError."""
    v = p.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v != int(v):
        raise InputError(f"{where}: {key}: expected an integer, got {v!r}")
    return int(v)


def load_poses(path: str | Path) -> PoseSet:
    """Read and validate poses; an InputError names the file, the pose and what is wrong.

    Reads a POSES JSON document (``{"joints": [names], "poses": [{"frame", "person", "xyz_m"}]}``) or the JSON
    lines ``ergo video`` writes (``poses.jsonl``; frames without a pose are skipped). ``joints`` may name the 18
    sitepose joints in any order, or the COCO-17, Human3.6M-17 or MediaPipe-33 layout, converted with
    :mod:`sitepose.core.skeleton` (no hands in COCO-17 or Human3.6M: those joints are not observed). A joint that
    was not seen is ``null`` (or ``[null, null, null]``); NaN is not JSON and is refused.
    """
    path = Path(path)
    poses, names = _records(path)
    if not isinstance(poses, list) or not poses:
        raise InputError(f"{path}: 'poses' must be a non-empty list (no record with 'xyz_m')")
    default_layout = "sitepose18" if names is None else _layout(names, str(path))
    frames, persons, joints, acts, times, clocks = [], [], [], [], [], []
    for i, p in enumerate(poses):
        where = f"{path}: pose {i} (frame {p.get('frame') if isinstance(p, dict) else '?'})"
        if not isinstance(p, dict) or "xyz_m" not in p:
            raise InputError(f"{where}: missing 'xyz_m'")
        layout, rec_names = default_layout, names
        if names is None and "joints" in p:
            layout, rec_names = _layout(p["joints"], where), p["joints"]
        ref = _LAYOUTS[layout]
        rec_names = list(ref) if rec_names is None else rec_names
        xyz = p["xyz_m"]
        if not isinstance(xyz, list) or len(xyz) != len(ref):
            raise InputError(f"{where}: expected {len(ref)} joints, got "
                             f"{len(xyz) if isinstance(xyz, list) else 'none'}")
        rows = []
        for name, row in zip(rec_names, xyz, strict=True):
            if row is None or (isinstance(row, list) and len(row) == 3 and all(v is None for v in row)):
                rows.append([np.nan] * 3)
                continue
            if not (isinstance(row, list) and len(row) == 3 and all(_is_number(v) for v in row)):
                raise InputError(f"{where}: joint {name}: expected [x, y, z] numbers or null, got {row!r}")
            if not all(np.isfinite(row)):
                raise InputError(f"{where}: joint {name}: NaN or infinite; write null for a joint not seen")
            rows.append(row)
        arr = np.array(rows, dtype=float)[[rec_names.index(n) for n in ref]]
        if layout != "sitepose18":
            arr = _CONVERT[layout](arr)[0]
        if not np.isfinite(arr).all(axis=1).any():
            raise InputError(f"{where}: no joint was seen (every joint is null)")
        frames.append(_int_field(p, "frame", i, where))
        persons.append(_int_field(p, "person", 0, where))
        joints.append(arr)
        acts.append(str(p.get("activity", "all")))
        t = p.get("t_s")
        times.append(float(t) if _is_number(t) else np.nan)
        clocks.append(p.get("clock") if isinstance(p.get("clock"), str) else None)
    return PoseSet(np.array(frames), np.array(persons), np.stack(joints), tuple(acts), np.array(times),
                   tuple(clocks))


def load_context_yaml(path: str | Path) -> dict:
    """A small YAML (or JSON) mapping of :class:`~sitepose.ergonomics.joint_angles.ErgoContext` fields.

    Read with :func:`sitepose.io.config.load_yaml_file` (binary files, deep nesting, alias bombs, NaN: one
    InputError naming the file).
    """
    from sitepose.io.config import load_yaml_file

    return load_yaml_file(path, "context")
