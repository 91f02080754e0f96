"""``sitepose markers``: track AprilTag pairs on an excavator arm, calibrate the ground, run the sensitivity study."""

from __future__ import annotations

from pathlib import Path

import typer

from sitepose.cli._common import fail, new_app, progress
from sitepose.io.results import JsonlWriter, write_json_atomic, write_text_atomic
from sitepose.io.video import open_source

app = new_app("sitepose markers")

_SOURCE = typer.Argument(..., help="Video file, image folder, image, camera index or stream URL.")
_RIG = typer.Option(..., "--rig", help="Rig YAML/JSON: tag family and size, link tags, camera, machine.")
_METHOD = typer.Option("planar", "--method", help="planar (the study's corner lines) or pnp (needs intrinsics).")


def csv_columns(links) -> list[str]:
    """The CSV's columns: the record's flat v2 fields (``tip_m`` split into x, y, z)."""
    cols = ["frame", "t_s", "clock"]
    for n in ("boom", "stick", "bucket"):
        cols += [f"{n}_abs_deg", f"{n}_status"]
    return cols + ["stick_rel_deg", "bucket_rel_deg", "tip_point", "tip_x_m", "tip_y_m", "tip_z_m", "tip_height_m",
                   "tip_depth_m", "quality", "reason"]


def csv_row(rec: dict, links) -> dict:
    row = {k: rec.get(k) for k in csv_columns(links)}
    tip = rec.get("tip_m") or (None, None, None)
    row.update(tip_x_m=tip[0], tip_y_m=tip[1], tip_z_m=tip[2])
    return row


def write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    """The table beside the JSONL, written whole and atomically (empty cells for null)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, columns, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: "" if row.get(k) is None else (f"{row[k]:.6g}" if isinstance(row[k], float) else row[k])
                    for k in columns})
    write_text_atomic(path, buf.getvalue())


def _iterate(source, tracker, max_frames: int | None, label: str):
    total = len(source.paths) if hasattr(source, "paths") else None
    if max_frames is not None and total is not None:
        total = min(total, max_frames)
    with progress(transient=True) as bar:
        task = bar.add_task(label, total=total)
        for frame in source:
            if max_frames is not None and frame.index >= max_frames:
                break
            yield frame, tracker.process(frame)
            bar.advance(task)


@app.command("track")
def track(
    source: str = _SOURCE,
    rig: Path = _RIG,
    out: Path = typer.Option(..., "--out", help="Output JSONL, one record a frame (flushed as written)."),
    method: str = _METHOD,
    overlay: Path | None = typer.Option(None, "--overlay", help="Write an annotated video here (mp4)."),
    ground: Path | None = typer.Option(None, "--ground", help="Ground calibration from calibrate-ground."),
    fps: float = typer.Option(0.0, "--fps", min=0.0, max=100000.0,
                              help="Frame rate of an image folder (0: the index is the time)."),
    max_frames: int | None = typer.Option(None, "--max-frames", min=1, help="Stop after this many frames."),
    filter_kind: str | None = typer.Option(None, "--filter", help="kalman or none (default: the rig's, kalman)."),
) -> None:
    """Track the arm's link angles, pins and tip depth in SOURCE; write OUT (JSONL), OUT.csv, OUT.summary.json."""
    from sitepose.markers.kinematics import load_ground
    from sitepose.markers.overlay import OverlayWriter, draw_overlay
    from sitepose.markers.rig import load_rig
    from sitepose.markers.track import MarkerTracker

    if filter_kind is not None and filter_kind not in ("kalman", "none"):
        raise fail(f"--filter: must be kalman or none, got {filter_kind!r}")
    r = load_rig(rig)
    tracker = MarkerTracker(r, method, load_ground(ground) if ground is not None else None, filter_kind=filter_kind)
    src = open_source(source, fps)
    writer = OverlayWriter(overlay, getattr(src, "fps", 0.0) or 30.0) if overlay is not None else None
    csv_path = out.with_suffix(".csv")
    rows = []
    try:
        with JsonlWriter(out) as jw:
            for frame, rec in _iterate(src, tracker, max_frames, "tracking"):
                jw.write(rec)
                rows.append(csv_row(rec, r.links))
                if writer is not None and frame.image is not None:
                    writer.write(draw_overlay(frame.image, tracker.last_detections, r, rec))
    finally:
        if writer is not None:
            writer.close()
        write_csv(csv_path, rows, csv_columns(r.links))
    summary = tracker.summary.to_dict(r)
    summary.update(source=str(source), rig=str(rig), method=method, filter=tracker.filter_kind, out=str(out),
                   csv=str(csv_path))
    write_json_atomic(out.with_name(out.stem + ".summary.json"), summary)
    rates = ", ".join(f"{k} {100 * v:.1f} %" for k, v in summary["reported_rate"].items())
    meas = ", ".join(f"{k} {100 * v:.1f} %" for k, v in summary["detection_rate"].items())
    fps_txt = f"{summary['frames_per_s']:.1f}" if summary["frames_per_s"] else "n/a"
    typer.echo(f"{summary['frames']} frames, {fps_txt} frames/s; link reported: {rates} (measured: {meas}); "
               f"wrote {out} and {csv_path.name}")
    for tag, link in summary["tags_never_seen"].items():
        typer.echo(f"warning: tag {tag} ({link}) never appeared in {summary['frames']} frames", err=True)
    if summary["bad_frames"]:
        typer.echo(f"warning: {len(tracker.summary.bad_frames)} unreadable frame(s), recorded as null", err=True)


@app.command("calibrate-ground")
def calibrate_ground_cmd(
    source: str = _SOURCE,
    rig: Path = _RIG,
    out: Path = typer.Option(..., "--out", help="Calibration JSON to write."),
    frame: int = typer.Option(0, "--frame", min=0, help="First frame with the bucket on the surface."),
    frames: int = typer.Option(5, "--frames", min=1, help="Frames to take the median over."),
    surface_height_m: float = typer.Option(0.0, "--surface-height-m", help="Height of the touched surface."),
    method: str = _METHOD,
    fps: float = typer.Option(0.0, "--fps", help="Frame rate of an image folder."),
) -> None:
    """Fix the machine's base height from frames where the bucket rests on a surface of known height."""
    from sitepose.markers.kinematics import calibrate_ground
    from sitepose.markers.rig import load_rig
    from sitepose.markers.track import MarkerTracker

    r = load_rig(rig)
    if r.machine is None:
        raise fail(f"{rig}: the rig names no machine (key 'machine'); the calibration needs its geometry")
    tracker = MarkerTracker(r, method)
    heights, used, point = [], [], None
    for f, rec in _iterate(open_source(source, fps), tracker, frame + frames, "calibrating"):
        if f.index >= frame and rec.get("tip_height_m") is not None:
            heights.append(rec["tip_height_m"])
            used.append(f.index)
            point = rec["tip_point"]
    if not heights:
        raise fail(f"{source}: the arm was not measured in frames {frame}..{frame + frames - 1}; no calibration")
    cal = calibrate_ground(heights, surface_height_m, point, used)
    cal.save(out)
    typer.echo(f"base height {cal.base_height_m:.3f} m from {len(used)} frame(s) ({point}, "
               f"spread {100 * cal.spread_m:.1f} cm); wrote {out}")


@app.command("sensitivity")
def sensitivity_cmd(
    out: Path = typer.Option(..., "--out", help="Folder for the CSV, PNG and markdown tables."),
    frames: int = typer.Option(40, "--frames", min=2, help="Frames per grid cell."),
    quick: bool = typer.Option(False, "--quick", help="A reduced grid (for tests and a first look)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the synthetic scenes."),
) -> None:
    """Re-create the marker study's Tables 1 and 3-6 on synthetic scenes, for both methods."""
    from sitepose.markers.sensitivity import full_grid, quick_grid, run_study

    grid = quick_grid() if quick else full_grid()
    with progress() as bar:
        task = bar.add_task("sensitivity", total=sum(len(t.cells) for t in grid))
        md = run_study(out, grid, frames=frames, rng=seed, on_cell=lambda: bar.advance(task))
    typer.echo(f"wrote {md}")
