"""Small inputs for the batch tests, made with the project's own generators (not a test module)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import yaml
from typer.testing import CliRunner

from sitepose.cli.main import app


def marker_clips(folder: Path, names=("a", "b"), frames: int = 4) -> Path:
    """Short MJPG clips of the synthetic marker scene and the rig that describes them; returns the rig path."""
    from sitepose.synthetic.marker_scene import (
        MarkerLayout,
        make_marker_scene,
        render_marker_frame,
        scene_rig_dict,
        sweep_inclinations_deg,
    )

    folder.mkdir(parents=True, exist_ok=True)
    scene = make_marker_scene(rng=0, width_px=480, height_px=270, distance_m=4.5,
                              layout=MarkerLayout(bucket_ids=(4, 5)), aim_inclinations_deg=(30.0, -60.0, -30.0))
    for k, name in enumerate(names):
        truth, _ = sweep_inclinations_deg(frames, 30.0, (30.0, -60.0 + 5 * k, -30.0), (3, 3, 3))
        v = cv2.VideoWriter(str(folder / f"{name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (480, 270))
        for i, a in enumerate(truth):
            v.write(render_marker_frame(scene, a, rng=i).image)
        v.release()
    rig = folder.parent / "rig.yaml"
    rig.write_text(yaml.safe_dump(scene_rig_dict(scene)))
    return rig


def poses_files(folder: Path, specs=(("p1", "squatting"), ("p2", "shoveling")), frames: int = 8) -> list[Path]:
    """POSES JSON files of synthetic workers (``sitepose ergo synth``)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, activity in specs:
        path = folder / f"{name}.json"
        res = CliRunner().invoke(app, ["ergo", "synth", activity, "--out", str(path), "--frames", str(frames)])
        assert res.exit_code == 0, res.output
        out.append(path)
    return out


def single_command(args: list[str], ref_dir: Path, out_name: str) -> Path:
    """Run one ``sitepose`` command in-process from ``ref_dir`` with ``--out out_name``, as a user would."""
    ref_dir.mkdir(parents=True, exist_ok=True)
    old = os.getcwd()
    os.chdir(ref_dir)
    try:
        res = CliRunner().invoke(app, [*args, "--out", out_name])
    finally:
        os.chdir(old)
    assert res.exit_code == 0, res.output
    return ref_dir / out_name


def sitepose_processes(needle: str) -> list[int]:
    """Pids of live processes whose command line contains ``needle`` (a test's own temporary path)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                state = (d / "stat").read_text().split(") ")[-1][:1]
            except OSError:
                continue
            if needle in cmd and "sitepose.cli.batch" in cmd and state != "Z":
                pids.append(int(d.name))
    return pids


def wait_for(cond, timeout_s: float = 60.0, step_s: float = 0.05):
    """Poll ``cond()`` until it returns something true (returned) or the time is up (AssertionError)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(step_s)
    raise AssertionError(f"condition not met within {timeout_s} s")
