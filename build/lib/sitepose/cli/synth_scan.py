"""``sitepose synth scan``: simulated sideways-VLP-16 updates of a workspace, with exact truth."""

from __future__ import annotations

from pathlib import Path

import typer


def scan(
    out: Path = typer.Option(Path("out/scans"), "--out", help="Folder for update_XXXXX.npy and truth.jsonl."),
    updates: int = typer.Option(3, min=1, help="Number of consecutive updates."),
    excavators: int = typer.Option(2, min=1, max=2, help="Machines in the scene (bucket, then gripper)."),
    update_s: float = typer.Option(2.4, help="Update interval (half a stepper revolution), s."),
    seed: int = typer.Option(0, help="Seed of the scene and the noise."),
    labels: bool = typer.Option(True, help="Also write per-point labels (labels/update_XXXXX.npy)."),
) -> None:
    """Write simulated LiDAR updates (N x 3 .npy, scan frame) and one truth record per update."""
    import numpy as np

    from sitepose.cli._common import progress
    from sitepose.io.results import JsonlWriter
    from sitepose.lidar.scanner import Vlp16Mount
    from sitepose.studies.lidar_scene import LABELS, random_scene, scene_at, simulate_update

    rng = np.random.default_rng(seed)
    scene = random_scene(rng, n_excavators=excavators)
    mount = Vlp16Mount(update_s=update_s)
    out.mkdir(parents=True, exist_ok=True)
    with JsonlWriter(out / "truth.jsonl") as w, progress() as bar:
        task = bar.add_task("updates", total=updates)
        for i in range(updates):
            u = simulate_update(scene_at(scene, i * update_s), mount, rng, t0_s=i * update_s)
            np.save(out / f"update_{i:05d}.npy", u.points_m.astype(np.float32))
            if labels:
                (out / "labels").mkdir(exist_ok=True)
                np.save(out / "labels" / f"update_{i:05d}.npy", u.labels.astype(np.int8))
            w.write({"update": i, "labels": LABELS, **u.truth})
            bar.advance(task)
    typer.echo(f"wrote {updates} updates to {out}")
