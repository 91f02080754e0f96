"""The ``sitepose`` command: one group per estimator, plus the demo."""

from __future__ import annotations

import typer

from sitepose import __version__
from sitepose.cli import batch, demo, ergo, keypoints, machine, markers, safety, scan, synth, view
from sitepose.cli._common import new_app

app = new_app("Pose of excavators and workers on construction sites: markers, images, LiDAR, ergonomics.")
app.add_typer(markers.app, name="markers", help="AprilTag arm monitoring: link angles and bucket-pin position.")
app.add_typer(keypoints.app, name="keypoints", help="Marker-less excavator keypoints from images, 2D and 3D.")
app.add_typer(scan.app, name="scan", help="LiDAR workspace modelling: segmentation, poses, distances.")
app.add_typer(ergo.app, name="ergo", help="Worker ergonomics: 3D pose, joint angles, REBA and RULA.")
app.add_typer(synth.app, name="synth", help="Synthetic data with exact truth: images, marker videos, scans.")
app.add_typer(machine.app, name="machine", help="The shared excavator model: presets, kinematics, error budget.")
app.add_typer(batch.app, name="batch", help="Many files through any stage: resumable, retried, local or on Ray.")
app.command("demo")(demo.demo)
app.command("safety")(safety.safety)
app.command("view")(view.view)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"sitepose {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """sitepose: measure what moves on a construction site."""


def main() -> None:
    """Console entry point."""
    app()
