"""``sitepose scan``: LiDAR workspace modelling (process a cloud or stream, the resolution table, Table 2)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from sitepose.cli._common import console, new_app, progress
from sitepose.errors import InputError

app = new_app("sitepose scan")


@app.command("process")
def process(
    input: Path = typer.Argument(..., help="A .ply/.pcd/.las/.laz/.npy cloud, a folder of them, a ROS 1 (.bag) or "
                                           "ROS 2 bag (PointCloud2 or VelodyneScan) or a Velodyne .pcap (VLP-16, "
                                           "VLP-32C, HDL-32E, Puck Hi-Res)."),
    out: Path = typer.Option(..., "--out", help="Workspace to write: X.jsonl (one update a line, written as it "
                                                "goes) or X.json (one document, rewritten after each update)."),
    sensor: str = typer.Option(None, "--sensor", help="Raw packets: the sensor (VLP-16, VLP-32C, HDL-32E, Puck "
                                                      "Hi-Res) where its product byte is wrong; default: the byte."),
    sensor_pose: str = typer.Option(None, "--sensor-pose", help="x,y,z,roll,pitch,yaw (m, deg) of the sensor in the "
                                                                "site frame (a sensor on a pole or a vehicle)."),
    ground: str = typer.Option("ransac", help="Ground method: ransac (plane) or nonflat (slopes)."),
    machine: str = typer.Option("", help="Machine preset or YAML (default: the shipped small excavator)."),
    topic: str = typer.Option(None, help="Bag topic (default: every PointCloud2/VelodyneScan topic)."),
    ply_dir: Path = typer.Option(None, "--ply-dir", help="Write a coloured segmented PLY per update here."),
    snapshot: Path = typer.Option(None, "--snapshot", help="Write a PNG top view of the last good update."),
    record: Path = typer.Option(None, "--record", help="Write an MCAP recording (Foxglove schemas) here."),
    stepper_update_s: float = typer.Option(None, "--stepper-update-s",
                                           help="Raw packets (VelodyneScan bag, pcap) of a sideways VLP-16 turned "
                                                "by a stepper: seconds per half revolution (one update); assembles "
                                                "the sweep in the scan frame."),
    mount_height_m: float = typer.Option(1.0, "--mount-height-m",
                                         help="With --stepper-update-s: the sensor's height above the scan frame."),
    estimate_geometry: bool = typer.Option(False, "--estimate-geometry/--fixed-geometry",
                                           help="Estimate each machine's link lengths, boom foot and body from its "
                                                "points (machines of unknown size; --machine is the start), "
                                                "refined over the stream, with their std in the output."),
    warm_start: bool = typer.Option(True, "--warm-start/--no-warm-start",
                                    help="Start each machine's fit from its pose in the last update (a stream); "
                                         "off: every update fitted from its points alone."),
) -> None:
    """Segment each update, find excavators and targets, and write poses and distances d1, d2, d3."""
    import numpy as np

    from sitepose.io.results import RewriteThrottle, write_json_atomic
    from sitepose.lidar.io import read_updates, write_segmented_ply
    from sitepose.lidar.workspace import WorkspaceConfig, WorkspaceTracker

    if ground not in ("ransac", "nonflat"):
        raise InputError(f"--ground: must be ransac or nonflat, got {ground!r}")
    cfg = WorkspaceConfig(ground=ground, warm_start=warm_start, estimate_geometry=estimate_geometry)
    if machine:
        from dataclasses import replace

        from sitepose.io.machines import load_machine

        cfg = replace(cfg, geometry=load_machine(machine), geometry_is_the_machine=True)
    sideways = None
    if stepper_update_s is not None:
        from sitepose.lidar.scanner import Vlp16Mount

        sideways = Vlp16Mount(update_s=stepper_update_s, height_m=mount_height_m)
    tracker = WorkspaceTracker(cfg)
    pose = None
    if sensor_pose is not None:
        from sitepose.lidar.io import sensor_pose_matrix

        pose = sensor_pose_matrix(sensor_pose)
    jsonl = out.suffix.lower() == ".jsonl"
    writer = None
    if jsonl:
        from sitepose.io.results import JsonlWriter

        writer = JsonlWriter(out)
    updates, last_good = [], None
    n_exc = bad = n_upd = n_contra = 0
    throttle = RewriteThrottle()
    recorder = None
    if record is not None:
        from sitepose.lidar.recording import McapRecorder

        recorder = McapRecorder(record, geometry=cfg.geometry)
    try:
        with progress(transient=True) as bar:
            task = bar.add_task("updates", total=None)
            for cu in read_updates(input, topic, sideways, sensor=sensor, sensor_pose=pose):
                times = cu.times()
                if cu.points_m is None:
                    rec = {"update": cu.index, "name": cu.name, **times, "reason": cu.error}
                else:
                    res = tracker.step(cu.points_m, cu.index, cu.t_s, with_segments=ply_dir is not None or
                                       snapshot is not None or recorder is not None)
                    if isinstance(res, dict):
                        rec = {**res, "name": cu.name, **times}
                    else:
                        rec = {**res.to_dict(), "name": cu.name, **times}
                        if ply_dir is not None and res.point_segments is not None:
                            write_segmented_ply(Path(ply_dir) / f"update_{cu.index:05d}.ply", cu.points_m,
                                                res.point_segments)
                        if res.excavators:
                            last_good = (cu.points_m, res)
                        if recorder is not None and res.ground is not None:
                            recorder.add(cu.t_s, cu.points_m, res)
                n_upd += 1
                n_exc += len(rec.get("excavators", []))
                n_contra += sum(bool((e.get("geometry") or {}).get("machine_file_check"))
                                for e in rec.get("excavators", []))
                bad += bool(rec.get("reason"))
                if writer is not None:
                    writer.write(rec)                       # one line per update, as it goes (a live view tails it)
                else:
                    updates.append(rec)
                    if throttle.due(time.monotonic()):      # a crash loses only the updates since the last rewrite
                        started = time.monotonic()
                        write_json_atomic(out, {"updates": updates})
                        throttle.wrote(started, time.monotonic())
                bar.advance(task)
    finally:
        if writer is not None:
            writer.close()
        if recorder is not None:
            recorder.close()
    if writer is None:
        write_json_atomic(out, {"updates": updates})
    if snapshot is not None and last_good is not None:
        from sitepose.io.report import save_figure
        from sitepose.viz.lidar import snapshot_figure

        save_figure(snapshot_figure(np.asarray(last_good[0])[:, :3], last_good[1]), snapshot)
    typer.echo(f"{n_upd} updates, {n_exc} excavator estimates, {bad} with a reason -> {out}")
    if n_contra:
        typer.echo(f"warning: {input}: --machine: the points contradict the machine file in {n_contra} estimates "
                   "(see each excavator's geometry.machine_file_check)", err=True)


@app.command("resolution")
def resolution(
    spin_hz: float = typer.Option(20.0, help="VLP-16 rotation rate (Hz)."),
    out: Path = typer.Option(None, "--out", help="Also write the table as JSON."),
) -> None:
    """The study's Table 1 (update interval, vertical lines, horizontal resolution) from the scanner model."""
    from rich.table import Table

    from sitepose.io.results import write_json_atomic
    from sitepose.lidar.scanner import resolution_table

    rows = resolution_table(spin_hz)
    t = Table(title=f"Sideways VLP-16 at {spin_hz:g} Hz: model vs study (Table 1)")
    for k in rows[0]:
        t.add_column(k)
    for r in rows:
        t.add_row(*(str(v) for v in r.values()))
    console.print(t)
    typer.echo("Lines = 16 x spin rate x update time; mean horizontal resolution = 180 deg / lines (half a stepper "
               "revolution gives the full cloud); vertical resolution = 360 deg x spin rate x 55.296 us. The study's "
               "line counts imply 18.8 to 20.0 Hz (a few revolutions lost per update), except its 2.5 s row "
               "(523 lines, 13.1 Hz) which does not follow the others; its resolutions equal 180 / its lines.")
    if out is not None:
        write_json_atomic(out, {"spin_hz": spin_hz, "rows": rows})


@app.command("evaluate")
def evaluate(
    out: Path = typer.Option(Path("out/lidar_table2.json"), "--out", help="Table 2 as JSON."),
    trials: int = typer.Option(20, min=1, help="Simulated updates."),
    excavators: int = typer.Option(2, min=1, max=2, help="Machines per scene."),
    seed: int = typer.Option(0, help="Seed of the simulated trials."),
) -> None:
    """The study's Table 2 (d1, d2, d3 errors, mean +- std) for line fitting, ICP and the kinematic fit."""
    from rich.table import Table

    from sitepose.io.results import write_json_atomic
    from sitepose.studies.lidar_evaluation import evaluate_trials, table2_rows

    with progress() as bar:
        task = bar.add_task("trials", total=trials)
        result = evaluate_trials(trials, seed, excavators, progress=lambda i: bar.advance(task))
    rows = table2_rows(result)
    t = Table(title=f"Table 2 on {trials} simulated updates ({result['machines_found']}/"
                    f"{result['machines_expected']} machines found), errors in m")
    for k in rows[0]:
        t.add_column(k)
    for r in rows:
        t.add_row(*(str(v) for v in r.values()))
    console.print(t)
    write_json_atomic(out, {**result, "table2": rows})
    typer.echo(f"wrote {out}")
