"""``sitepose markers``: track AprilTag pairs on an excavator arm, calibrate the ground, run the sensitivity study."""

from __future__ import annotations

from pathlib import Path

import typer

from sitepose.cli._common import fail, new_app, progress
from sitepose.errors import CalibrationError
from sitepose.io.results import JsonlWriter, companion_path, write_json_atomic, write_text_atomic
from sitepose.io.video import LossTally, gap_record, open_source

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
    from sitepose.io.video import frame_total

    total = frame_total(source, max_frames)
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
    csv_path = companion_path(out, ".csv")
    rows = []
    lost = LossTally()
    try:
        with JsonlWriter(out) as jw:
            for frame, rec in _iterate(src, tracker, max_frames, "tracking"):
                lost.add(frame)
                if frame.gap is not None:  # frames lost to damage: one contract gap record for the run
                    jw.write(gap_record(frame))
                    continue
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
                   csv=str(csv_path), lost=lost.to_dict())
    write_json_atomic(companion_path(out, ".summary.json"), summary)
    rates = ", ".join(f"{k} {100 * v:.1f} %" for k, v in summary["reported_rate"].items())
    meas = ", ".join(f"{k} {100 * v:.1f} %" for k, v in summary["detection_rate"].items())
    fps_txt = f"{summary['frames_per_s']:.1f}" if summary["frames_per_s"] else "n/a"
    typer.echo(f"{summary['frames']} frames, {fps_txt} frames/s; link reported: {rates} (measured: {meas}); "
               f"{lost.summary()}; wrote {out} and {csv_path.name}")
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
    from sitepose.studies.markers_sensitivity import full_grid, quick_grid, run_study

    grid = quick_grid() if quick else full_grid()
    with progress() as bar:
        task = bar.add_task("sensitivity", total=sum(len(t.cells) for t in grid))
        md = run_study(out, grid, frames=frames, rng=seed, on_cell=lambda: bar.advance(task))
    typer.echo(f"wrote {md}")


_BOARD = typer.Option("7x5:0.04:0.03:5x5_100", "--board",
                      help="ChArUco board: COLSxROWS:SQUARE_M:MARKER_M[:DICT], or the board.yaml written by "
                           "'markers board'.")


@app.command("board")
def board_cmd(
    out: Path = typer.Option(..., "--out", help="board.png or board.pdf (a board.yaml beside it describes it)."),
    board: str = _BOARD,
    dpi: float = typer.Option(300.0, "--dpi", help="Resolution of the PNG (and of the PDF's image)."),
) -> None:
    """Write a ChArUco calibration board to print at 100 % (its stated size), and its description."""
    import cv2
    import yaml

    from sitepose.markers.calibrate import board_image, parse_board

    spec = parse_board(board)
    if out.suffix.lower() not in (".png", ".pdf"):
        raise fail(f"{out}: --out: must end in .png or .pdf")
    img = board_image(spec, dpi)
    if out.suffix.lower() == ".png":
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise fail(f"{out}: cannot encode the board image")
        from sitepose.io.results import write_bytes_atomic

        write_bytes_atomic(out, buf.tobytes())
    else:
        import io

        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from sitepose.io.results import write_bytes_atomic

        h_in, w_in = (v / dpi for v in img.shape)
        fig = plt.figure(figsize=(w_in, h_in), dpi=dpi)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_axis_off()
        buf = io.BytesIO()
        fig.savefig(buf, format="pdf", dpi=dpi)
        plt.close(fig)
        write_bytes_atomic(out, buf.getvalue())
    write_text_atomic(out.with_suffix(".yaml"), yaml.safe_dump({"board": spec.to_dict()}, sort_keys=False))
    w_mm, h_mm = (1000 * v for v in spec.size_m)
    typer.echo(f"wrote {out} and {out.with_suffix('.yaml').name}: {spec.squares_x}x{spec.squares_y} squares of "
               f"{1000 * spec.square_m:.1f} mm ({w_mm:.0f} x {h_mm:.0f} mm board); print at 100 % and check one "
               f"square with a ruler")


def _views(source: str, every: int, max_views: int):
    src = open_source(source, 0.0)
    for frame in src:
        if frame.image is None or frame.index % every:
            continue
        yield frame.name or f"frame {frame.index}", frame.image
        max_views -= 1
        if max_views <= 0:
            break


@app.command("calibrate")
def calibrate_cmd(
    source: str = typer.Argument(..., help="Image folder, image or video of the board in many poses."),
    out: Path = typer.Option(..., "--out", help="Camera file to write (YAML)."),
    board: str = _BOARD,
    every: int = typer.Option(1, "--every", min=1, max=100000, help="Use every Nth frame (videos)."),
    max_views: int = typer.Option(60, "--max-views", min=1, max=1000, help="At most this many views."),
) -> None:
    """Camera intrinsics and distortion from views of a ChArUco board; per-view and overall RMS."""
    import yaml

    from sitepose.markers.calibrate import calibrate_views, parse_board

    spec = parse_board(board)
    with progress(transient=True) as bar:
        task = bar.add_task("calibrating", total=None)

        def views():
            for v in _views(source, every, max_views):
                bar.advance(task)
                yield v

        try:
            cal = calibrate_views(views(), spec)
        except CalibrationError as exc:  # name the views' source, as every error line names its file
            raise CalibrationError(f"{source}: {str(exc).removeprefix('calibrate: ')}") from None
    data = cal.to_dict()
    data["calibration"]["source"] = str(source)
    write_text_atomic(out, yaml.safe_dump(data, sort_keys=False))
    c = cal.camera
    worst = max(zip(cal.per_view_rms_px, cal.views, strict=True))
    typer.echo(f"fx {c.fx:.1f} fy {c.fy:.1f} cx {c.cx:.1f} cy {c.cy:.1f} px, dist "
               f"{', '.join(f'{v:.4f}' for v in c.dist)}; RMS {cal.rms_px:.3f} px over {len(cal.views)} views "
               f"(worst {worst[0]:.3f} px: {worst[1]}); wrote {out}")
    for name, why in list(cal.skipped.items())[:10]:
        typer.echo(f"warning: {name}: skipped: {why}", err=True)


@app.command("ground-pose")
def ground_pose_cmd(
    image: Path = typer.Argument(..., help="One image of the board lying flat on the ground."),
    camera: Path = typer.Option(..., "--camera", help="Camera file from 'markers calibrate'; updated in place."),
    board: str = _BOARD,
    thickness_m: float = typer.Option(0.0, "--board-thickness-m", min=0.0, max=0.5,
                                      help="Height of the board's face above the ground."),
) -> None:
    """Write the camera's pose over the ground (world_from_camera: height, pitch, roll) into the camera file."""
    import yaml

    from sitepose.core.camera import PinholeCamera
    from sitepose.io.video import read_image
    from sitepose.markers.calibrate import ground_pose, parse_board
    from sitepose.markers.rig import load_camera_file

    spec = parse_board(board)
    cam_spec, _ = load_camera_file(camera)
    cam = PinholeCamera(cam_spec.fx_px, cam_spec.fy_px, cam_spec.cx_px, cam_spec.cy_px, cam_spec.width_px,
                        cam_spec.height_px, tuple(cam_spec.dist))
    gp = ground_pose(read_image(image), cam, spec, thickness_m)
    data = yaml.safe_load(camera.read_text())
    data["world_from_camera"] = {**gp.to_dict(), "source": str(image)}
    write_text_atomic(camera, yaml.safe_dump(data, sort_keys=False))
    typer.echo(f"camera {gp.height_m:.3f} m over the ground, pitch {gp.pitch_deg:.2f} deg, roll {gp.roll_deg:.2f} "
               f"deg (board RMS {gp.rms_px:.3f} px, {gp.corners} corners); wrote world_from_camera into {camera}")
