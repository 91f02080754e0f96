"""``sitepose ergo``: score poses, analyse a video, evaluate against truth, synthesise workers, convert MoCap."""

from __future__ import annotations

from pathlib import Path

import typer

from sitepose.cli._common import new_app, progress, renamed_options

app = new_app("sitepose ergo")

_CTX_HELP = "YAML of task inputs video cannot show (load_kg, coupling, static_over_1min, ...); options override it."


def _context(context_file, load_kg, coupling, static, repeated, rapid, shock, sitting, supported, wrist_twist):
    from sitepose.ergonomics.joint_angles import ErgoContext
    from sitepose.ergonomics.posefile import load_context_yaml

    d = load_context_yaml(context_file) if context_file else {}
    for key, val in (("load_kg", load_kg), ("coupling", coupling), ("static_over_1min", static),
                     ("repeated_small_range", repeated), ("rapid_large_change", rapid),
                     ("shock_or_rapid_force", shock), ("sitting", sitting), ("arm_supported_or_leaning", supported),
                     ("wrist_twist", wrist_twist)):
        if val is not None:
            d[key] = val
    return ErgoContext.from_dict(d, str(context_file or "options"))


def _ctx_options():
    return dict(
        context_file=typer.Option(None, "--context", help=_CTX_HELP),
        load_kg=typer.Option(None, "--load-kg", help="Load or force handled (kg)."),
        coupling=typer.Option(None, "--coupling", help="REBA coupling: 0 good, 1 fair, 2 poor, 3 unacceptable."),
        static=typer.Option(None, "--static/--no-static", help="A body part held static over 1 min."),
        repeated=typer.Option(None, "--repeated/--no-repeated", help="Small-range actions repeated >4 per min."),
        rapid=typer.Option(None, "--rapid/--no-rapid", help="Rapid large changes in posture or unstable base."),
        shock=typer.Option(None, "--shock/--no-shock", help="Shock or rapid build-up of force."),
        sitting=typer.Option(None, "--sitting/--no-sitting", help="The worker sits (no REBA knee adjustment)."),
        supported=typer.Option(None, "--supported/--no-supported", help="Arm supported or person leaning."),
        wrist_twist=typer.Option(None, "--wrist-twist", help="RULA wrist twist: 1 mid-range, 2 end of range."),
    )


_O = _ctx_options()


@app.command("score")
def score(poses: Path = typer.Argument(..., help="POSES JSON ({joints: [names], poses: [{frame, person, xyz_m}]}; "
                                                 "COCO-17 / Human3.6M / MediaPipe names are converted) or the "
                                                 "poses.jsonl of `ergo video`; a joint not seen is null."),
          out: Path = typer.Option(..., "--out", help="SCORES.jsonl, one line per pose (a .csv is written beside)."),
          context_file: Path = _O["context_file"], load_kg: float = _O["load_kg"], coupling: int = _O["coupling"],
          static: bool = _O["static"], repeated: bool = _O["repeated"], rapid: bool = _O["rapid"],
          shock: bool = _O["shock"], sitting: bool = _O["sitting"], supported: bool = _O["supported"],
          wrist_twist: int = _O["wrist_twist"]) -> None:
    """Score REBA and RULA for every pose (both sides, the worse reported; worst case over joints not seen)."""
    import numpy as np

    from sitepose.ergonomics.posefile import load_poses
    from sitepose.ergonomics.report import write_csv
    from sitepose.ergonomics.scoring import score_joints
    from sitepose.io.results import JsonlWriter, companion_path

    ctx = _context(context_file, load_kg, coupling, static, repeated, rapid, shock, sitting, supported, wrist_twist)
    ps = load_poses(poses)
    scored = score_joints(ps.joints_m, ctx)
    records = []
    with JsonlWriter(out, fsync=False) as w, progress(transient=True) as bar:
        task = bar.add_task("writing scores", total=scored.n)
        for i in range(scored.n):
            t = float(ps.t_s[i]) if ps.t_s is not None and np.isfinite(ps.t_s[i]) else None
            clock = (ps.clocks[i] if ps.clocks else None) or ("stream" if t is not None else None)
            rec = {"frame": int(ps.frames[i]), "person": int(ps.persons[i]), "t_s": t, "clock": clock,
                   "reason": None, **scored.record(i), "context": ctx.to_dict()}
            w.write(rec)
            records.append(rec)
            bar.advance(task)
    write_csv(records, companion_path(out, ".csv"))
    reba, _ = scored.worse("reba")
    rula, _ = scored.worse("rula")
    partial = sum(1 for r in records if r["reba"]["assumed"] or r["rula"]["assumed"])
    typer.echo(f"{scored.n} poses -> {out}; REBA {reba.min()}..{reba.max()} (mean {reba.mean():.2f}), "
               f"RULA {rula.min()}..{rula.max()} (mean {rula.mean():.2f}); {partial} poses with joints not seen "
               f"(scored as the worst case over them)")


@app.command("synth")
def synth(activity: str = typer.Argument(..., help="Activity name, or 'all' (see `sitepose ergo activities`)."),
          out: Path = typer.Option(..., "--out", help="POSES JSON to write."),
          frames: int = typer.Option(60, help="Frames per activity."),
          noise_mm: float = typer.Option(0.0, "--noise-mm", help="Gaussian joint noise (mm, per axis)."),
          seed: int = typer.Option(0, help="Random seed.")) -> None:
    """Write synthetic worker poses of one construction activity (or all) as a POSES file with exact truth."""
    import numpy as np

    from sitepose.ergonomics.posefile import poses_to_dict
    from sitepose.errors import InputError
    from sitepose.io.results import write_json_atomic
    from sitepose.synthetic.workers import ACTIVITIES, activity_motion

    names = sorted(ACTIVITIES) if activity == "all" else [activity]
    rng = np.random.default_rng(seed)
    doc, k = None, 0
    for person, name in enumerate(names):
        if name not in ACTIVITIES:
            raise InputError(f"activity: unknown {name!r}; expected 'all' or one of {sorted(ACTIVITIES)}")
        m = activity_motion(name, frames, rng=rng)
        j = m.joints_m + rng.normal(0, noise_mm / 1000.0, m.joints_m.shape)
        d = poses_to_dict(j, np.arange(frames) + k, np.full(frames, person))
        for p in d["poses"]:
            p["activity"] = name
        doc = d if doc is None else {**doc, "poses": doc["poses"] + d["poses"]}
        k += frames
    write_json_atomic(out, doc, indent=None)
    typer.echo(f"{len(doc['poses'])} poses of {', '.join(names)} -> {out}")


@app.command("activities")
def activities() -> None:
    """List the synthetic construction activities and their task context."""
    from sitepose.synthetic.workers import ACTIVITIES

    for a in ACTIVITIES.values():
        typer.echo(f"{a.name:22s} {a.description}  context={a.context}")


@app.command("evaluate")
def evaluate(pred: Path = typer.Argument(..., help="Predicted POSES JSON."),
             gt: Path = typer.Argument(..., help="Ground-truth POSES JSON (poses matched by frame and person; an "
                                                 "'activity' field per pose groups the tables)."),
             out: Path = typer.Option(None, "--out", help="Write the tables as JSON."),
             context_file: Path = _O["context_file"]) -> None:
    """MPJPE, PA-MPJPE and per-activity mean/std of absolute angle and score differences (the study's Tables 8-12)."""
    import numpy as np

    from sitepose.ergonomics.metrics import ergo_tables
    from sitepose.ergonomics.posefile import load_poses
    from sitepose.ergonomics.scoring import score_joints
    from sitepose.errors import InputError
    from sitepose.io.results import write_json_atomic

    ctx = _context(context_file, None, None, None, None, None, None, None, None, None)
    p, g = load_poses(pred), load_poses(gt)
    gi = {(int(f), int(q)): i for i, (f, q) in enumerate(zip(g.frames, g.persons, strict=True))}
    pairs = [(i, gi[(int(f), int(q))]) for i, (f, q) in enumerate(zip(p.frames, p.persons, strict=True))
             if (int(f), int(q)) in gi]
    if not pairs:
        raise InputError(f"{pred}: no pose matches a (frame, person) of {gt}")
    pi, gj = np.array(pairs).T
    acts = np.asarray(g.activities)[gj]
    tables = ergo_tables(p.joints_m[pi], g.joints_m[gj], score_joints(p.joints_m[pi], ctx),
                         score_joints(g.joints_m[gj], ctx), acts)
    tables["matched"] = len(pairs)
    tables["unmatched_pred"] = int(len(p.frames) - len(pairs))
    if out:
        write_json_atomic(out, tables)
    _print_tables(tables)


def _print_tables(tables: dict) -> None:
    from rich.table import Table

    from sitepose.cli._common import console

    for name in ("table8", "table9", "table10", "table11", "table12"):
        rows = tables[name]
        t = Table(title=name)
        for k in rows[0]:
            t.add_column(k.replace("_deg", "").replace("_flexion", ""))
        for r in rows:
            t.add_row(*(f"{v:.2f}" if isinstance(v, float) else ("-" if v is None else str(v)) for v in r.values()))
        console.print(t)
    console.print(f"matched poses: {tables['matched']}, unmatched predictions: {tables['unmatched_pred']}")


@app.command("mocap")
def mocap(markers: Path = typer.Argument(..., help="Vicon-style CSV: frame, <MARKER>_x/_y/_z in mm (48 markers)."),
          out: Path = typer.Option(..., "--out", help="COCO-style 3D annotation JSON (3DMPPE/CP3D layout)."),
          poses: Path = typer.Option(None, "--poses", help="Also write the 18 joints as a POSES file."),
          distance_m: float = typer.Option(4.0, help="Camera distance from the subject (m)."),
          height_m: float = typer.Option(1.5, help="Camera height (m)."),
          azimuth_deg: float = typer.Option(0.0, help="Camera direction around the subject (deg, 0 = +x)."),
          width_px: int = typer.Option(1280), image_height_px: int = typer.Option(720, "--image-height-px"),
          hfov_deg: float = typer.Option(60.0, help="Horizontal field of view (deg).")) -> None:
    """Convert 48-marker MoCap to the 18 joints and COCO-style JSON with 3D, projected 2D and the camera."""
    import numpy as np

    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import look_at
    from sitepose.ergonomics.mocap import joints_from_markers, read_marker_csv, to_coco3d
    from sitepose.ergonomics.posefile import poses_to_dict
    from sitepose.io.results import write_json_atomic

    m = read_marker_csv(markers)
    j = joints_from_markers(m)
    centre = np.nanmean(j[:, 13], axis=0)
    a = np.radians(azimuth_deg)
    eye = centre + np.array([distance_m * np.cos(a), distance_m * np.sin(a), 0.0])
    eye[2] = height_m
    cam = PinholeCamera.from_fov(width_px, image_height_px, hfov_deg)
    doc = to_coco3d(j, cam, look_at(eye, centre))
    write_json_atomic(out, doc, indent=None)
    if poses:
        write_json_atomic(poses, poses_to_dict(j), indent=None)
    typer.echo(f"{len(j)} frames of 48 markers -> 18 joints -> {out}")


@app.command("video")
@renamed_options(onnx="model")
def video(source: str = typer.Argument(..., help="Video file, image folder, image, camera index or stream URL."),
          out: Path = typer.Option(..., "--out", help="Folder for poses.jsonl, poses.csv, overlay.mp4, report.html."),
          max_people: int = typer.Option(8, help="Most people tracked at once."),
          pitch_down_deg: float | None = typer.Option(None, help="Camera pitch below the horizon (deg; default 0, or "
                                                          "from --camera)."),
          camera: Path = typer.Option(None, "--camera", help="Camera file from `markers calibrate` (intrinsics, "
                                                             "distortion) and `markers ground-pose` (pitch, roll)."),
          max_frames: int = typer.Option(None, help="Stop after this many frames."),
          no_overlay: bool = typer.Option(False, "--no-overlay", help="Skip the overlay video."),
          model: Path = typer.Option(None, "--model", help="Use this ONNX 3D pose model instead of MediaPipe "
                                                            "(contract in sitepose.ergonomics.backends.onnx)."),
          lifter: str = typer.Option(None, "--lifter", help="Lift MediaPipe's 2D joints to 3D with a lifter instead "
                                                             "of using its world landmarks: 'shipped' (the one "
                                                             "inside sitepose) or a .pt from `ergo train-lifter`."),
          focal_px: float = typer.Option(None, "--focal-px", help="Camera focal length (px) given to the lifter "
                                                                   "(default 0.86 x image width)."),
          bent_passes: bool = typer.Option(True, "--bent-passes/--no-bent-passes",
                                           help="Where a worker is bent deeply, also run MediaPipe on the crop "
                                                "mirrored and turned 90 deg and keep the skeleton that best explains "
                                                "the silhouette, on a wider crop (legs right more often; such "
                                                "frames cost 4 runs, side by side)."),
          context_file: Path = _O["context_file"], load_kg: float = _O["load_kg"], coupling: int = _O["coupling"],
          static: bool = _O["static"], repeated: bool = _O["repeated"], rapid: bool = _O["rapid"],
          shock: bool = _O["shock"], sitting: bool = _O["sitting"], supported: bool = _O["supported"],
          wrist_twist: int = _O["wrist_twist"]) -> None:
    """3D pose (MediaPipe, offline), REBA/RULA per frame and person, quality gate, overlay video and HTML report."""
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend
    from sitepose.ergonomics.video import analyse_frames
    from sitepose.errors import InputError
    from sitepose.io.video import frame_total, open_source

    if model is not None and lifter is not None:
        raise InputError("ergo video: give --model or --lifter, not both")
    if camera is not None and focal_px is not None:
        raise InputError("ergo video: give --camera or --focal-px, not both")
    lens = _camera_lens(camera) if camera is not None else {}
    if pitch_down_deg is None:
        pitch_down_deg = lens.get("pitch_down_deg", 0.0)
    else:
        lens.pop("world_from_camera_rot", None)        # an explicit pitch overrides the file's
    ctx = _context(context_file, load_kg, coupling, static, repeated, rapid, shock, sitting, supported, wrist_twist)
    src = open_source(int(source) if source.isdigit() else source)
    total = frame_total(src, max_frames)
    if model is not None:
        from sitepose.ergonomics.backends.onnx import OnnxPoseBackend

        backend = OnnxPoseBackend(model, pitch_down_deg=pitch_down_deg,
                                  world_from_camera_rot=lens.get("world_from_camera_rot"))
    else:
        backend = MediaPipeBackend(max_people=max_people, pitch_down_deg=pitch_down_deg,
                                   world_from_camera_rot=lens.get("world_from_camera_rot"), bent_passes=bent_passes)
        if lifter is not None:
            from sitepose.ergonomics.backends.lifted import LiftedBackend

            try:
                backend = LiftedBackend(None if lifter == "shipped" else Path(lifter), backend, focal_px=focal_px,
                                        pitch_down_deg=pitch_down_deg,
                                        **{k: v for k, v in lens.items() if k != "pitch_down_deg"})
            except BaseException:
                backend.close()
                raise
    try:
        with progress() as bar:
            task = bar.add_task("frames", total=total)
            summary = analyse_frames(src, getattr(src, "fps", 0.0) or 0.0, out, backend, ctx,
                                     overlay=not no_overlay, max_frames=max_frames,
                                     progress=lambda: bar.advance(task))
    finally:
        backend.close()
    typer.echo(f"{summary['frames']} frames, {summary['scored_poses']} poses scored "
               f"({summary['trusted_poses']} trusted), {summary['no_person_frames']} frames with no person, "
               f"{summary['skipped_frames']} skipped (too small for the pose backend), {summary['lost_summary']}, "
               f"{summary['loop_fps']:.1f} frames/s -> {summary['report']}")


def _camera_lens(path: Path) -> dict:
    """The camera arguments of the backends from a camera file: intrinsics, size and distortion (the lifter's) and,
    when its ground pose was measured, the camera's rotation (every backend's) and pitch."""
    import numpy as np

    from sitepose.markers.rig import load_camera_file

    cam, wfc = load_camera_file(path)
    out: dict = {"camera_K": np.array([[cam.fx_px, 0.0, cam.cx_px], [0.0, cam.fy_px, cam.cy_px], [0.0, 0.0, 1.0]]),
                 "camera_size_px": (cam.width_px, cam.height_px), "dist": tuple(cam.dist)}
    if wfc is not None:
        rot = np.asarray(wfc, float)[:3, :3]
        out["world_from_camera_rot"] = rot
        out["pitch_down_deg"] = float(np.degrees(np.arcsin(np.clip(-rot[2, 2], -1.0, 1.0))))
    return out


@app.command("synth-coco")
def synth_coco(n: int = typer.Argument(..., help="Number of annotated poses."),
               out: Path = typer.Option(..., "--out", help="COCO-style 3D annotation JSON."),
               seed: int = typer.Option(0, help="Random seed.")) -> None:
    """Synthetic COCO-style 3D annotations (keypoints_cam in mm, intrinsics per image) of the 14 activities."""
    from sitepose.io.results import write_json_atomic
    from sitepose.studies.ergonomics_truth import synthetic_coco3d

    write_json_atomic(out, synthetic_coco3d(n, rng=seed), indent=None)
    typer.echo(f"{n} annotations -> {out}")


@app.command("train-lifter")
def train_lifter_cmd(train: Path = typer.Argument(None, help="COCO-style 3D annotations to train on (or --renders)."),
                     out: Path = typer.Option(..., "--out", help="Model file (.pt)."),
                     test: Path = typer.Option(None, "--test", help="Annotations to evaluate on."),
                     renders: int = typer.Option(None, "--renders", help="Train the study's way instead: render "
                                                 "the 14 activities from this many training views each, run "
                                                 "MediaPipe on them and train on MediaPipe's own output (64: the "
                                                 "shipped lifter; renders cached in ~/.cache/sitepose-lifter)."),
                     inputs: str = typer.Option(None, "--inputs", help="With --renders: what the lifter reads, "
                                                "'landmarks' (the 18 joints and BlazePose's 33 landmarks, trained "
                                                "on the renders alone: the shipped lifter, the default) or "
                                                "'joints' (the 18 joints, with synthetic poses: the earlier "
                                                "recipe). Annotations train a 'joints' lifter."),
                     seeds: int = typer.Option(1, help="With --renders: lifters from this many training seeds, "
                                                       "saved as one ensemble (their mean; the shipped one: 3)."),
                     steps: int = typer.Option(None, help="Optimiser steps (default 1000; with --renders 24000, "
                                                          "6000 with --inputs joints)."),
                     hidden: int = typer.Option(256, help="Network width."),
                     seed: int = typer.Option(0, help="Random seed (the first training seed with --renders).")) -> None:
    """Train the root-relative 3D pose (2D-to-3D lifting) network; print MPJPE against the mean-pose baseline."""
    from sitepose.ergonomics.backends.torch import LifterConfig, evaluate_lifter, save_lifter, train_lifter
    from sitepose.ergonomics.mocap import load_coco3d
    from sitepose.errors import InputError

    test_data = load_coco3d(test) if test is not None else None   # a bad file is named before any training
    if (train is None) == (renders is None):
        raise InputError("train-lifter: give either annotations to train on or --renders VIEWS, not both")
    if inputs not in (None, "landmarks", "joints"):
        raise InputError(f"train-lifter: --inputs must be landmarks or joints, got {inputs!r}")
    if renders is not None:
        from sitepose.ergonomics.backends.torch import INPUTS_JOINTS, INPUTS_LANDMARKS
        from sitepose.studies.lifter_training import render_lifters

        if renders < 1 or seeds < 1:
            raise InputError(f"train-lifter: --renders {renders} and --seeds {seeds} must be at least 1")
        reads = INPUTS_JOINTS if inputs == "joints" else INPUTS_LANDMARKS
        if test_data is not None and reads == INPUTS_LANDMARKS:
            raise InputError("train-lifter: --test annotations have no BlazePose landmarks; a --inputs landmarks "
                             "lifter is measured by benchmarks/ergonomics_lifter3d.py (or use --inputs joints)")
        with progress() as bar:
            tasks: dict[str, object] = {}

            def show(stage: str, done: int, total: int) -> None:
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=total)
                bar.update(tasks[stage], completed=done)

            models, recipe = render_lifters(renders, tuple(range(seed, seed + seeds)), steps or None, hidden=hidden,
                                            progress=show, inputs=reads)
        save_lifter(models, out, info=recipe)
        n_act = len(recipe["activities"]) + len(recipe["upright_activities"])
        typer.echo(f"{len(models)} lifter(s) reading {reads} from {recipe['real_2d_frames']} MediaPipe frames of "
                   f"{renders} views x {n_act} activities and {recipe['synthetic_poses']} synthetic poses -> {out}")
        if test_data is not None:
            from sitepose.ergonomics.backends.torch import load_lifter

            ev = evaluate_lifter(load_lifter(out), test_data)
            typer.echo(f"test MPJPE {ev['mpjpe_mm']:.1f} mm (mean-pose baseline {ev['mean_pose_mpjpe_mm']:.1f} mm)")
        return
    if inputs == "landmarks":
        raise InputError("train-lifter: annotations have no BlazePose landmarks; --inputs landmarks needs --renders")
    data = load_coco3d(train)
    model, hist = train_lifter(data, LifterConfig(hidden=hidden), steps=steps or 1000, rng=seed)
    save_lifter(model, out)
    ev = evaluate_lifter(model, test_data if test_data is not None else data)
    typer.echo(f"loss {hist[0] * 1000:.1f} -> {hist[-1] * 1000:.1f} mm; {'test' if test else 'train'} MPJPE "
               f"{ev['mpjpe_mm']:.1f} mm (mean-pose baseline {ev['mean_pose_mpjpe_mm']:.1f} mm) -> {out}")
