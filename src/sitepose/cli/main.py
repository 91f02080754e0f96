"""The ``sitepose`` command: one group per estimator, plus the demo."""

from __future__ import annotations

import typer

from sitepose import __version__
from sitepose.cli._common import new_app

app = new_app("Pose of excavators and workers on construction sites: markers, images, LiDAR, ergonomics.")

# Each CLI module is imported in its own function, so that a bare install (no extras) still runs the commands it
# can, and the layer test sees every import.
def _markers():
    from sitepose.cli import markers
    return markers


def _keypoints():
    from sitepose.cli import keypoints
    return keypoints


def _scan():
    from sitepose.cli import scan
    return scan


def _ergo():
    from sitepose.cli import ergo
    return ergo


def _synth():
    from sitepose.cli import synth
    return synth


def _machine():
    from sitepose.cli import machine
    return machine


def _batch():
    from sitepose.cli import batch
    return batch


def _demo():
    from sitepose.cli import demo
    return demo


def _safety():
    from sitepose.cli import safety
    return safety


def _view():
    from sitepose.cli import view
    return view


#: (name, module, the extra it needs, help); groups first, then single commands.
GROUPS = (
    ("markers", _markers, "markers", "AprilTag arm monitoring: link angles and bucket-pin position."),
    ("keypoints", _keypoints, "nn", "Marker-less excavator keypoints from images, 2D and 3D."),
    ("scan", _scan, "lidar", "LiDAR workspace modelling: segmentation, poses, distances."),
    ("ergo", _ergo, "pose", "Worker ergonomics: 3D pose, joint angles, REBA and RULA."),
    ("synth", _synth, "render", "Synthetic data with exact truth: images, marker videos, scans."),
    ("machine", _machine, "all", "The shared excavator model: presets, kinematics, error budget."),
    ("batch", _batch, "all", "Many files through any stage: resumable, retried, local or on Ray."),
)
COMMANDS = (("demo", _demo, "all"), ("safety", _safety, "all"), ("view", _view, "view"))


def _needs_extra(name: str, extra: str, exc: ModuleNotFoundError):
    """A command that says which extra a bare install lacks, in one line (exit 2), whatever it is given."""

    def missing(ctx: typer.Context) -> None:
        typer.echo(f"error: sitepose {name}: needs {exc.name}, which this install lacks: "
                   f"pip install 'sitepose[{extra}]'", err=True)
        raise typer.Exit(2)

    return missing


def _module(load):
    try:
        return load(), None
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] == "sitepose":
            raise
        return None, exc


_ANY_ARGS = {"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []}
for _name, _mod, _extra, _help in GROUPS:
    _m, _exc = _module(_mod)
    if _m is not None:
        app.add_typer(_m.app, name=_name, help=_help)
    else:
        app.command(_name, help=f"{_help} (needs sitepose[{_extra}])", context_settings=_ANY_ARGS)(
            _needs_extra(_name, _extra, _exc))
for _name, _mod, _extra in COMMANDS:
    _m, _exc = _module(_mod)
    if _m is not None:
        app.command(_name)(getattr(_m, _name))
    else:
        app.command(_name, help=f"(needs sitepose[{_extra}])", context_settings=_ANY_ARGS)(
            _needs_extra(_name, _extra, _exc))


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
