"""``sitepose safety``: alerts from a machine stream joined with a worker stream by time."""

from __future__ import annotations

from pathlib import Path

import typer

from sitepose.errors import InputError


def geometry_lookup(default: str | None = None):
    """(machine name or None, stage) -> geometry, cached: the name, else ``default``, else the stage's own default
    (LiDAR: its shipped small excavator; markers and keypoints: midsize-20t)."""
    from functools import cache

    from sitepose.io.machines import load_machine

    @cache
    def get(name: str | None, kind: str | None = None):
        name = name or default
        if name is None and kind == "lidar":
            from sitepose.lidar.machine_model import default_machine

            return default_machine()
        return load_machine(name or "midsize-20t")

    return get


def _matrix(text: str | None, key: str):
    import numpy as np

    if text is None:
        return None
    try:
        m = np.array([float(v) for v in text.replace(";", ",").split(",")], float).reshape(4, 4)
    except ValueError:
        raise InputError(f"{key}: expected 16 comma-separated numbers (a 4x4 matrix, row by row)") from None
    if not np.allclose(m[3], [0, 0, 0, 1]) or not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6):
        raise InputError(f"{key}: not a rigid transform (rotation rows orthonormal, last row 0 0 0 1)")
    return m


def safety(
    machines: Path = typer.Argument(..., help="Machine stream: markers track JSONL, scan process JSON/JSONL or "
                                              "keypoints predict JSONL (with --camera for 3D)."),
    workers: Path = typer.Argument(None, help="Worker stream: ergo video poses.jsonl (xyz_m per person)."),
    site: Path = typer.Option(None, "--site", help="Site YAML: thresholds, marker machines' placement, utilities."),
    out: Path = typer.Option(..., "--out", help="Alerts JSONL (one record per alert event, flushed)."),
    machine: str = typer.Option(None, help="Machine preset or YAML (default: the site's, else the stage's)."),
    world_from_machines: str = typer.Option(None, "--world-from-machines",
                                            help="4x4 (16 numbers, row by row) from the machine stream's frame."),
    world_from_workers: str = typer.Option(None, "--world-from-workers",
                                           help="4x4 (16 numbers, row by row) from the worker stream's frame."),
) -> None:
    """Alerts: a worker inside a swing radius or within clearance of a machine, the bucket below dig depth or
    near a marked utility; with severity, distance and the records they came from."""
    from sitepose.cli._common import progress
    from sitepose.io.results import JsonlWriter
    from sitepose.safety.records import V1Warner, classify, read_records
    from sitepose.safety.site import load_site
    from sitepose.safety.stream import alert_stream

    s = load_site(site)
    mrec = read_records(machines)
    wrec = read_records(workers) if workers is not None else []
    first = next((r for r in mrec if "gap" not in r), None)
    kind = classify(first) if first else None
    if kind not in ("markers", "lidar", "keypoints"):
        raise InputError(f"{machines}: not a machine stream (markers, LiDAR or keypoints records)")
    if wrec and not any("xyz_m" in r for r in wrec):
        raise InputError(f"{workers}: xyz_m: no worker joints in the stream (use ergo video's poses.jsonl)")
    default = machine or (s.machines[0].machine if kind == "markers" and s.machines else None)
    stats: dict = {}
    counts: dict = {}
    with JsonlWriter(out, fsync=False) as w, progress(transient=True) as bar:
        task = bar.add_task("updates", total=len(mrec))
        for a in alert_stream(_advance(mrec, bar, task), wrec, s, geometry_lookup(default), V1Warner(str(machines)),
                              _matrix(world_from_machines, "--world-from-machines"),
                              _matrix(world_from_workers, "--world-from-workers"), stats):
            w.write(a)
            if a["event"] == "start":
                counts[a["alert"]] = counts.get(a["alert"], 0) + 1
    made = ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) or "none"
    typer.echo(f"{stats['updates']} machine updates ({stats['no_pose']} machine states without a pose, "
               f"{stats['unjoined']} updates with no worker within {s.thresholds.join_tolerance_s:g} s); "
               f"alerts started: {made}; {stats['alerts']} records -> {out}")


def _advance(records, bar, task):
    for r in records:
        yield r
        bar.advance(task)
