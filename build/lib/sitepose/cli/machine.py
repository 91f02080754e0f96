"""``sitepose machine``: inspect presets and machine files, and the tip-error budget."""

from __future__ import annotations

import json

import numpy as np
import typer

from sitepose.cli._common import check_choice, check_range, new_app
from sitepose.core.kinematics import KEYPOINT_NAMES, forward_kinematics, tip_error
from sitepose.core.poses import jsonable
from sitepose.io.machines import load_machine, preset_names

app = new_app("The shared excavator model.")


def _angle(option: str, value: float) -> float:
    return check_range(option, value, -360, 360)


@app.command("list")
def list_presets() -> None:
    """List the built-in machine presets."""
    for name in preset_names():
        typer.echo(name)


@app.command("show")
def show(machine: str = typer.Argument(..., help="Preset name or machine YAML file."),
         boom_deg: float = 30.0, stick_deg: float = -90.0, bucket_deg: float = -60.0, swing_deg: float = 0.0) -> None:
    """Validate a machine, print its geometry and the keypoints at one pose (JSON)."""
    for opt, v in (("--boom-deg", boom_deg), ("--stick-deg", stick_deg), ("--bucket-deg", bucket_deg),
                   ("--swing-deg", swing_deg)):
        _angle(opt, v)
    g = load_machine(machine)
    kp = forward_kinematics(g, np.radians([swing_deg, boom_deg, stick_deg, bucket_deg]))
    out = {"name": g.name, "boom_m": g.boom_m, "stick_m": g.stick_m, "bucket_m": g.bucket_m,
           "boom_foot_m": [g.boom_foot_x_m, g.boom_foot_z_m],
           "marker_offsets_deg": np.degrees(g.marker_offsets_rad).round(4).tolist(),
           "limits_deg": {"lower": np.degrees(g.limits.lower_rad).round(3).tolist(),
                          "upper": np.degrees(g.limits.upper_rad).round(3).tolist()},
           "keypoints_m": kp.round(4).tolist()}
    typer.echo(json.dumps(jsonable(out), indent=1, allow_nan=False))


@app.command("tip-error")
def tip_error_cmd(machine: str = typer.Argument("midsize-20t"), sigma_deg: float = 0.742,
                  boom_deg: float = 30.0, stick_deg: float = -60.0, angles: str = "absolute",
                  point: str = "stick_bucket", samples: int = 20000, seed: int = 0) -> None:
    """Position error of a keypoint from link-angle error: first order, Monte Carlo and the study's rule."""
    check_range("--sigma-deg", sigma_deg, 0, 90)
    _angle("--boom-deg", boom_deg)
    _angle("--stick-deg", stick_deg)
    check_choice("--angles", angles, ("absolute", "relative"))
    check_choice("--point", point, KEYPOINT_NAMES)
    check_range("--samples", samples, 2, 10_000_000)
    check_range("--seed", seed, 0, 2**63 - 1)
    g = load_machine(machine)
    r = tip_error(g, np.radians([0, boom_deg, stick_deg, 0]), np.radians([0, sigma_deg, sigma_deg, 0]),
                  point=point, angles=angles, n_samples=samples, rng=seed)
    typer.echo(json.dumps(jsonable(r.to_dict()), indent=1, allow_nan=False))
