"""``sitepose keypoints``: train, evaluate, predict, export the marker-less excavator keypoint models."""

from __future__ import annotations

from pathlib import Path

import typer

from sitepose.cli._common import err_console, fail, new_app, progress

app = new_app("sitepose keypoints")
MODEL_HELP = ("Model file, or a shipped model's name (wide, compact, randomised: also trained on randomised looks, "
              "for real cameras); default: the shipped wide model.")
BACKEND_HELP = "Network runtime: onnxruntime, or torch (the same outputs; onnxruntime about 3 x faster on a CPU)."
ROT_HELP = ("Test-time rotations of each crop in degrees, comma-separated, e.g. '-12,12'; 'none' for none "
            "(default: the model file's).")
DET_HELP = "Detector score needed to report a machine (default: the model file's, chosen on validation sets)."


def _angles(text: str | None) -> tuple[float, ...] | None:
    """``--rotations``: None keeps the model file's, 'none' gives no rotated views."""
    from sitepose.errors import InputError

    if text is None:
        return None
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--rotations: expected degrees separated by commas, e.g. -12,12; got {text!r}") from None


def _threads(n: int) -> None:
    import torch

    torch.set_num_threads(max(1, n))


@app.command()
def train(data: list[Path] = typer.Option(..., "--data", help="COCO keypoints folder(s) from `sitepose synth images`."),
          out: Path = typer.Option(..., "--out", help="Model file to write (.pt)."),
          config: str = typer.Option("compact", help="Keypoint network: compact, wide, paper or tiny."),
          parts: str = typer.Option("keypoints,detector,lifting", help="What to train (comma list)."),
          steps: int = typer.Option(3000, help="Keypoint-network steps."),
          detector_steps: int = typer.Option(1500, help="Detector steps."),
          detector_config: str = typer.Option("pose", help="Machine detector: pose (the shipped one: wide, plus each "
                                              "keypoint's offset from the centre), wide (2 x 48) or small (1 x 32)."),
          detector_noise_images: float = typer.Option(0.0, help="Share of detector samples replaced by a random-"
                                                      "noise image with no machine (negatives; images of "
                                                      "empty sites in --data are negatives too)."),
          batch: int = typer.Option(16, help="Batch size."),
          lr: float = typer.Option(1e-3, help="Learning rate (Adam, cosine decay)."),
          seed: int = typer.Option(0, help="Seed: the same seed and data give the same model."),
          resume: bool = typer.Option(False, help="Continue from OUT.<part>.ckpt when present."),
          time_budget_s: float = typer.Option(0.0, help="Stop each network after this many seconds (0: no limit)."),
          lifting_samples: int = typer.Option(100000, help="Synthetic 2D-3D pairs for the lifting network."),
          noise_from: list[Path] = typer.Option(None, "--noise-from", help="Annotated folder(s) on which to "
                                                "measure the keypoint and detector networks' 2D errors; the "
                                                "lifting network trains with that noise (default: a fixed model)."),
          init: Path = typer.Option(None, help="Start from this model file's networks for the parts not trained."),
          finetune: bool = typer.Option(False, help="Also start the trained parts from --init's weights (same "
                                                    "configs) instead of from scratch."),
          threads: int = typer.Option(2, help="Torch threads."),
          device: str = typer.Option("cpu", help="Torch device for the keypoint network and the detector: cpu, "
                                                 "cuda, cuda:N (benchmarks/train_gpu.sh).")) -> None:
    """Train the keypoint network, the machine detector and the lifting network; write one model file.

    Each network is checkpointed (OUT.<part>.ckpt: weights, optimiser, step and losses, every 200 steps and at the
    end, also when --time-budget-s stops it); ``--resume`` continues from there, so a long training can run in
    pieces of any length with the same result as one run (same seed and data).
    """
    import time

    from sitepose.io.machines import load_machine
    from sitepose.keypoints.dataset import load_coco
    from sitepose.keypoints.hourglass import get_config
    from sitepose.keypoints.lifting import LiftingConfig, train_lifting
    from sitepose.keypoints.modelfile import KeypointModel, load_model, save_model
    from sitepose.keypoints.train import DETECTOR_CONFIGS, train_network

    _check_range("--steps", steps, 1)
    _check_range("--detector-steps", detector_steps, 1)
    _check_range("--batch", batch, 1)
    _check_range("--threads", threads, 1, 256)
    _check_range("--detector-noise-images", detector_noise_images, 0.0, 1.0)
    if not lr > 0:
        raise fail(f"--lr: must be > 0, got {lr}")
    if device != "cpu":
        import torch

        if not device.startswith("cuda") or not torch.cuda.is_available():
            raise fail(f"--device: {device!r} is not available here (torch.cuda.is_available() is "
                       f"{torch.cuda.is_available()})")
    _threads(threads)
    wanted = {p.strip() for p in parts.split(",") if p.strip()}
    if not wanted or wanted - {"keypoints", "detector", "lifting"}:
        raise fail(f"--parts: choose from keypoints, detector, lifting; got {parts!r}")
    if "keypoints" not in wanted and init is None:
        raise fail("--parts: without 'keypoints', give --init MODEL to take the keypoint network from")
    if finetune and init is None:
        raise fail("--finetune: give --init MODEL to start from")
    cfg = get_config(config)
    if detector_config not in DETECTOR_CONFIGS:
        raise fail(f"--detector-config: choose from {', '.join(DETECTOR_CONFIGS)}; got {detector_config!r}")
    records = [r for d in data for r in load_coco(d)]
    base = load_model(init) if init else None
    meta = dict(base.meta) if base else {}
    meta.setdefault("train", {})
    machines = sorted({a.machine for r in records for a in r.annotations if a.machine})
    budget = time_budget_s or None
    kp_net = base.keypoints if base else None
    det_net = base.detector if base else None
    lift_net = base.lifting if base else None
    t_all = time.perf_counter()
    from sitepose.io.results import companion_path

    parts_todo = (("keypoints", cfg, steps), ("detector", DETECTOR_CONFIGS[detector_config], detector_steps))
    for part, cfg_p, n_steps in parts_todo:
        if part not in wanted:
            continue
        with progress() as bar:
            task = bar.add_task(f"train {part}", total=n_steps)
            net, rep = train_network(records, cfg_p, kind=part, steps=n_steps, batch=batch, lr=lr, seed=seed,
                                     checkpoint=companion_path(out, f".{part}.ckpt", (".pt",)), resume=resume,
                                     time_budget_s=budget, noise_prob=detector_noise_images,
                                     init=(kp_net if part == "keypoints" else det_net) if finetune else None,
                                     device=device,
                                     on_step=lambda s, loss, t=task, p=part: bar.update(t, completed=s,
                                                                                description=f"{p} loss {loss:.3f}"))
        meta["train"][part] = {"config": cfg_p.to_dict(), "steps": rep.steps, "seconds": rep.seconds,
                               "samples": rep.samples, "batch": batch, "lr": lr, "seed": seed,
                               "final_loss": float(sum(rep.losses[-50:]) / max(len(rep.losses[-50:]), 1)),
                               "data": [str(d) for d in data], "n_images": len(records)}
        if part == "detector":
            meta["train"][part].update(noise_images=detector_noise_images,
                                       n_empty_images=sum(1 for r in records if not r.annotations))
        if part == "keypoints":
            kp_net = net
        else:
            det_net = net
    if "lifting" in wanted:
        known = sorted(set(machines) | set(meta.get("machines", [])))   # --init's machines too
        geoms = [load_machine(m) for m in (known or ["midsize-20t", "kuka-kr120"])]
        noise = None
        if noise_from:
            noise = _measure_noise(KeypointModel(kp_net, det_net, None, meta), noise_from)
            meta["noise_model"] = noise.to_dict()
            meta.pop("noise_measured_on", None)   # --init's record; train.lifting.noise_from says it now
            err_console.print(f"measured 2D error model: {noise.to_dict()}")
        t0 = time.perf_counter()
        with progress() as bar:
            task = bar.add_task("train lifting", total=8)
            lift_net, rep = train_lifting(geoms, n_train=lifting_samples, epochs=8, config=LiftingConfig(dropout=0.1),
                                          noise=noise, seed=seed, progress=lambda: bar.advance(task))
        meta["train"]["lifting"] = {**rep, "seconds": round(time.perf_counter() - t0, 1),
                                    "machines": [g.name for g in geoms],
                                    "noise_from": [str(d) for d in noise_from or []]}
    meta["machines"] = sorted(set(meta.get("machines", [])) | set(machines))
    save_model(out, KeypointModel(kp_net, det_net, lift_net, meta))
    err_console.print(f"trained in {time.perf_counter() - t_all:.0f} s")
    typer.echo(f"model: {out}")


def _measure_noise(model, folders: list[Path]):
    """The 2D error model of ``model``'s keypoint and detector networks on annotated folders."""
    from sitepose.keypoints.dataset import load_coco
    from sitepose.keypoints.evaluate import evaluate as run_eval
    from sitepose.keypoints.evaluate import measured_noise_model
    from sitepose.keypoints.predict import Predictor

    records = [r for d in folders for r in load_coco(d)]
    with progress() as bar:
        task = bar.add_task("measure 2D errors", total=len(records))
        res = run_eval(records, Predictor(model), three_d=False, on_image=lambda: bar.advance(task))
    return measured_noise_model(res)


def _load_camera_file(path: Path | None):
    if path is None:
        return None, None
    import yaml

    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import RigidTransform
    from sitepose.errors import InputError

    try:
        d = yaml.safe_load(path.read_text())
        cam = PinholeCamera.from_dict(d["camera"])
        wfc = RigidTransform.from_matrix(d["world_from_camera"], "world", "camera") if d.get(
            "world_from_camera") is not None else None
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: camera file needs 'camera' {{fx, fy, cx, cy}} and 'world_from_camera' 4x4 "
                         f"({type(exc).__name__}: {exc})") from None
    return cam, wfc


def _rate_progress():
    """The project's progress bar plus a frames-per-second column (rate; the ETA column needs a total)."""
    from rich.progress import Progress, ProgressColumn
    from rich.text import Text

    class Rate(ProgressColumn):
        def render(self, task) -> Text:
            return Text(f"{task.speed:.1f} frames/s" if task.speed else "- frames/s")

    base = progress()
    return Progress(*base.columns, Rate(), console=base.console)


def _check_range(name: str, value, lo=None, hi=None) -> None:
    from sitepose.errors import InputError

    if value is None:
        return
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = f"in [{lo}, {hi}]" if lo is not None and hi is not None else f">= {lo}" if lo is not None else f"<= {hi}"
        raise InputError(f"{name}: must be {rng}, got {value}")


def _coco_ids(images: str) -> dict[str, int]:
    """File name -> image id from an ``annotations.json`` beside an ``images/`` folder (the layout of
    ``sitepose synth images`` and of COCO), so ``--coco-results`` can be scored against it; else empty."""
    import json

    folder = Path(images)
    ann = folder.parent / "annotations.json"
    if not (folder.is_dir() and ann.is_file()):
        return {}
    try:
        return {Path(im["file_name"]).name: int(im["id"]) for im in json.loads(ann.read_text())["images"]}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _coco_result(image_id: int, pred) -> dict:
    """One detection in pycocotools' keypoint results format (``COCO.loadRes``): visibility flag 1 for a keypoint
    predicted from the fit (occluded), 2 otherwise; score = detector score x mean keypoint confidence."""
    import numpy as np

    vis = np.where(pred.occluded, 1, 2) if pred.occluded is not None else np.full(4, 2)
    kp = np.column_stack([pred.keypoints_px, vis]).ravel()
    x, y, w, h = (float(v) for v in pred.bbox_px)
    return {"image_id": int(image_id), "category_id": 1, "keypoints": [round(float(v), 3) for v in kp],
            "bbox": [x, y, w, h], "score": float(pred.score * float(np.mean(pred.confidence)))}


@app.command()
def predict(images: str = typer.Argument(..., help="Image, folder of images, video file, camera index or URL."),
            out: Path = typer.Option(..., "--out", help="JSONL output, one line per image."),
            model: Path = typer.Option(None, help=MODEL_HELP),
            det_threshold: float = typer.Option(None, "--det-threshold", help=DET_HELP),
            backend: str = typer.Option("onnxruntime", help=BACKEND_HELP),
            rotations: str = typer.Option(None, help=ROT_HELP),
            overlay: Path = typer.Option(None, help="Folder for overlay PNGs, or a .mp4 file."),
            camera: Path = typer.Option(None, help="YAML/JSON with 'camera' intrinsics and 'world_from_camera' "
                                                   "(4x4): enables 3D joints_m by the kinematic fit."),
            machine: str = typer.Option("midsize-20t", help="Machine preset or YAML for 3D."),
            choose: bool = typer.Option(False, "--choose/--no-choose",
                                        help="With --camera: choose each keypoint among candidates (heatmap peaks, "
                                             "the detector's keypoints) by the excavator model; keypoints none "
                                             "explains are predicted from the fit and flagged 'occluded' (off by "
                                             "default: measured no better, docs/keypoints.md)."),
            lift: bool = typer.Option(False, help="Also give the lifting network's 3D (joints_lifted_m)."),
            static_camera: bool = typer.Option(False, "--static-camera",
                                               help="Frames of one fixed camera with machines standing still: "
                                                    "also write OUT.sequence.jsonl, 3D by the sequence fit "
                                                    "(needs --camera)."),
            coco_results: Path = typer.Option(None, "--coco-results",
                                              help="Also write the detections as COCO keypoint results (JSON list "
                                                   "for pycocotools' loadRes); image ids from an annotations.json "
                                                   "beside the images folder, else the frame index."),
            threads: int = typer.Option(2, help="CPU threads (torch and onnxruntime).")) -> None:
    """Keypoints of every excavator in each image: JSONL with bbox_px, keypoints_px and joints_m (with --camera).

    Records follow the output contract v2 (docs/contracts.md): ``frame``, ``t_s`` with ``clock`` "stream",
    ``name``, ``machines`` (each with ``fit``: ``swing_deg``, ``boom_abs_deg``, ``stick_rel_deg``,
    ``bucket_rel_deg``, ``stick_abs_deg``, ``bucket_abs_deg``, ``reason``) and ``reason`` (null); a frame that
    cannot be read gives a ``gap`` record and the stream goes on.
    """
    import cv2

    from sitepose.io.machines import load_machine
    from sitepose.io.results import JsonlWriter, companion_path, write_json_atomic
    from sitepose.io.video import LossTally, frame_total, gap_record, open_source
    from sitepose.keypoints.draw import draw_machines
    from sitepose.keypoints.modelfile import load_model
    from sitepose.keypoints.predict import Predictor

    _check_range("--det-threshold", det_threshold, 0.0, 1.0)
    _check_range("--threads", threads, 1, 256)
    angles = _angles(rotations)
    for a in angles or ():
        _check_range("--rotations", a, -90.0, 90.0)
    _threads(threads)
    cam, wfc = _load_camera_file(camera)
    if static_camera and (cam is None or wfc is None):
        raise fail("--static-camera needs --camera with 'camera' and 'world_from_camera'")
    predictor = Predictor(load_model(model), det_threshold=det_threshold, rotations_deg=angles, backend=backend,
                          choose=choose)
    geom = load_machine(machine) if cam is not None else None
    source = open_source(images)
    total = frame_total(source)
    ids = _coco_ids(images) if coco_results is not None else {}
    results: list[dict] = []
    seen: list[tuple[int, list]] = []
    writer_video = None
    n = 0
    lost = LossTally()
    with JsonlWriter(out) as w, _rate_progress() as bar:
        task = bar.add_task("predict", total=total)
        for frame in source:
            if lost.add(frame):  # a gap frame or an unreadable image: one gap record, counted in the summary
                w.write({**gap_record(frame), "frame": frame.index, "name": frame.name})
                n += max(frame.lost, 1)
                bar.advance(task)
                continue
            preds = predictor.predict(frame.image, cam, wfc, geom, fit=cam is not None and wfc is not None,
                                      lift=lift)
            w.write({"frame": frame.index, "t_s": frame.t_s, "clock": "stream", "name": frame.name,
                     "machines": [p.to_dict() for p in preds], "reason": None})
            if coco_results is not None:
                image_id = ids.get(frame.name, frame.index)
                results.extend(_coco_result(image_id, p) for p in preds)
            if static_camera:
                seen.append((frame.index, preds))
            if overlay is not None:
                img = draw_machines(frame.image, preds)
                if overlay.suffix.lower() in (".mp4", ".avi"):
                    if writer_video is None:
                        overlay.parent.mkdir(parents=True, exist_ok=True)
                        if overlay.suffix.lower() == ".mp4":  # H.264 (browsers play it), renamed when complete
                            from sitepose.io.video_writer import VideoWriter

                            writer_video = VideoWriter(overlay, fps=source.fps or 10.0,
                                                       frame_size=(img.shape[1], img.shape[0]))
                        else:
                            writer_video = cv2.VideoWriter(str(overlay), cv2.VideoWriter_fourcc(*"MJPG"),
                                                           source.fps or 10.0, (img.shape[1], img.shape[0]))
                    writer_video.write(img)
                else:
                    overlay.mkdir(parents=True, exist_ok=True)
                    cv2.imwrite(str(overlay / f"{frame.index:06d}.png"), img)
            n += 1
            bar.advance(task)
    if writer_video is not None:
        writer_video.release()
    if coco_results is not None:
        write_json_atomic(coco_results, results)
        typer.echo(f"{len(results)} COCO keypoint results -> {coco_results}")
    typer.echo(f"{n} frames ({lost.summary()}; each gap written as a gap record) -> {out}")
    if static_camera:
        _write_sequence_fits(companion_path(out, ".sequence.jsonl"), seen, cam, wfc, geom)


def _write_sequence_fits(path: Path, seen: list, cam, wfc, geom) -> None:
    """Link the detections into tracks of machines standing still and write each track's sequence fit."""
    import numpy as np

    from sitepose.io.results import JsonlWriter
    from sitepose.keypoints.sequence_fit import fit_static_sequence, link_static_tracks

    feet = [np.array([p.keypoints_px[0] for p in preds]).reshape(-1, 2) for _, preds in seen]
    boxes = [np.array([p.bbox_px for p in preds]).reshape(-1, 4) for _, preds in seen]
    tracks = link_static_tracks(feet, boxes)
    rows = []
    with progress() as bar:
        task = bar.add_task("sequence fit", total=len(tracks))
        for k, track in enumerate(tracks):
            preds = [seen[t][1][i] for t, i in track]
            fits = fit_static_sequence(np.stack([p.keypoints_px for p in preds]), cam, wfc, geom,
                                       np.stack([p.confidence for p in preds]))
            for (t, i), f in zip(track, fits, strict=True):
                d = f.to_dict()
                joints = d.pop("joints_m")
                d.pop("joints_world_m")
                rows.append({"frame": seen[t][0], "machine": i, "track": k,
                             "joints_m": joints if f.success else None, "fit": d})
            bar.advance(task)
    with JsonlWriter(path) as w:
        for row in sorted(rows, key=lambda r: (r["frame"], r["machine"])):
            w.write(row)
    typer.echo(f"{len(tracks)} tracks, {len(rows)} sequence fits -> {path}")


@app.command()
def evaluate(data: Path = typer.Option(..., "--data", help="COCO keypoints folder with truth."),
             model: Path = typer.Option(None, help=MODEL_HELP),
             det_threshold: float = typer.Option(None, "--det-threshold", help=DET_HELP),
             backend: str = typer.Option("onnxruntime", help=BACKEND_HELP),
             rotations: str = typer.Option(None, help=ROT_HELP),
             out: Path = typer.Option(None, help="JSON file for the tables."),
             limit: int = typer.Option(0, help="Evaluate only the first N images (0: all)."),
             three_d: bool = typer.Option(True, "--3d/--no-3d", help="Kinematic fit and lifting in 3D."),
             threads: int = typer.Option(2, help="CPU threads (torch and onnxruntime).")) -> None:
    """Score a model on annotated images: per-joint px / mm, length error, PCK, COCO OKS AP, 3D, speed."""
    from rich.table import Table

    from sitepose.cli._common import console
    from sitepose.io.results import write_json_atomic
    from sitepose.keypoints.dataset import load_coco
    from sitepose.keypoints.evaluate import evaluate as run_eval
    from sitepose.keypoints.modelfile import load_model
    from sitepose.keypoints.predict import Predictor

    _threads(threads)
    records = load_coco(data)
    if limit:
        records = records[:limit]
    predictor = Predictor(load_model(model), det_threshold=det_threshold, rotations_deg=_angles(rotations),
                          backend=backend)
    with progress() as bar:
        task = bar.add_task("evaluate", total=len(records))
        res = run_eval(records, predictor, three_d=three_d, on_image=lambda: bar.advance(task))
    table = Table(title=f"per keypoint ({data})")
    cols = ["keypoint", "err_px", "err_pct_diag", "err_mm", "err_px_visible", "err_px_occluded", "err3d_fit_mm",
            "err3d_lift_mm"]
    for c in cols:
        table.add_column(c)
    for row in res.per_joint:
        table.add_row(*[row[c] if isinstance(row[c], str) else ("-" if row[c] is None else f"{row[c]:.2f}")
                        for c in cols])
    console.print(table)
    for k, v in res.summary.items():
        console.print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
    for row in res.by_distance:
        console.print(row)
    if out is not None:
        write_json_atomic(out, {"data": str(data), "model": str(predictor.model.path), **res.to_dict()})
        typer.echo(f"tables: {out}")


@app.command()
def export(out: Path = typer.Option(..., "--out", help="Folder for keypoints.onnx, detector.onnx, lifting.onnx."),
           model: Path = typer.Option(None, help=MODEL_HELP)) -> None:
    """Export the networks to ONNX and check them against PyTorch (onnxruntime)."""
    from sitepose.keypoints.export import export_onnx, onnx_parity
    from sitepose.keypoints.modelfile import load_model

    m = load_model(model)
    paths = export_onnx(m, out)
    for name, diff in onnx_parity(m, paths).items():
        typer.echo(f"{paths[name]}: max |onnxruntime - torch| = {diff:.2e}")


@app.command("imu-compare")
def imu_compare(out: Path = typer.Option(..., "--out", help="Folder for trajectory.csv, trajectory.png, summary.json."),
                machine: str = typer.Option("kuka-kr120", help="Machine preset (the study used the KUKA lab arm)."),
                model: Path = typer.Option(None, help="Model file whose lifting network and measured 2D error "
                                                      "model are used (default: shipped)."),
                seed: int = typer.Option(0, help="Seed.")) -> None:
    """The study's 16-point x 10-repeat trajectory: vision (fit, lifting) against four fused IMUs and the truth."""
    from sitepose.io.machines import load_machine
    from sitepose.io.report import save_figure
    from sitepose.io.results import write_json_atomic
    from sitepose.keypoints.lifting import NoiseModel
    from sitepose.keypoints.modelfile import load_model
    from sitepose.studies.imu_compare import compare_trajectory

    m = load_model(model)
    noise = NoiseModel(**m.meta["noise_model"]) if m.meta.get("noise_model") else NoiseModel()
    res = compare_trajectory(load_machine(machine), noise, lifting_net=m.lifting, rng=seed)
    out.mkdir(parents=True, exist_ok=True)
    res.write_csv(out / "trajectory.csv")
    save_figure(res.figure(), out / "trajectory.png")
    write_json_atomic(out / "summary.json", {"machine": machine, "noise_model": noise.to_dict(), **res.summary()})
    for k, v in res.summary().items():
        typer.echo(f"{k}: {v:.1f}")
