"""Shared CLI pieces: the error-to-one-line group, the shared options, the console and a progress bar.

Every command of a group made by :func:`new_app` gets, without an edit of its own:

- ``--quiet/-q`` (no progress bars, no ``info`` lines) and ``--verbose/-v`` (more detail; on an internal error
  the traceback), read through :func:`verbosity`;
- a check, before the command runs, of every output it names (``--out``, ``--overlay``, ``--ply-dir``,
  ``--snapshot``, ``--record``): no file in the way, a writable folder, not read-only (exit 1 otherwise);
- one ``error: <file>: <key>: <what is wrong>`` line on stderr for every failure, never a traceback: sitepose's
  own errors with their ``exit_code`` (2 bad input, 1 an output that cannot be written), any other ``OSError`` at
  write time with 1, a bad option or choice with 2 (one wording: ``error: --opt: 'x' is not one of 'a', 'b'``).
"""

from __future__ import annotations

import errno
import functools
import os
import sys
import traceback
from pathlib import Path, PurePath

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text
from typer import _click as click
from typer._click import exceptions as _ce
from typer.core import TyperGroup
from typer.exceptions import Abort as _Abort
from typer.exceptions import Exit as _Exit
from typer.main import get_command as _get_command

from sitepose.errors import InputError, SiteposeError

__all__ = ["SiteposeGroup", "check_choice", "check_range", "console", "err_console", "fail", "info", "new_app",
           "progress", "renamed_options", "verbosity"]

console = Console()
err_console = Console(stderr=True)

_STATE = {"verbosity": 0}


def verbosity() -> int:
    """-1 with ``--quiet``, 0 normally, 1 with ``--verbose``."""
    return _STATE["verbosity"]


def info(message: str) -> None:
    """An information line on stderr, silenced by ``--quiet``."""
    if _STATE["verbosity"] >= 0:
        typer.echo(message, err=True)


def _one_line(message: str) -> str:
    return " ".join(str(message).split())


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` as one line on stderr and return the exit (code 2 unless told) to raise."""
    typer.echo(f"error: {_one_line(message)}", err=True)
    return typer.Exit(code)


def check_choice(option: str, value: str, choices) -> str:
    """``value`` if it is one of ``choices``, else InputError in the one wording every command uses."""
    choices = list(choices)
    if value not in choices:
        raise InputError(f"{option}: {value!r} is not one of {', '.join(repr(c) for c in choices)}")
    return value


def check_range(option: str, value: float, lo: float | None = None, hi: float | None = None, *,
                lo_open: bool = False) -> float:
    """``value`` if finite and within [lo, hi] (``(lo, hi]`` with ``lo_open``), else InputError naming the option."""
    import math

    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{option}: must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{option}: must be a finite number, got {value}")
    below = lo is not None and (v <= lo if lo_open else v < lo)
    if below or (hi is not None and v > hi):
        lo_txt = "" if lo is None else f"{'>' if lo_open else '>='} {lo:g}"
        hi_txt = "" if hi is None else f"<= {hi:g}"
        raise InputError(f"{option}: must be {' and '.join(t for t in (lo_txt, hi_txt) if t)}, got {value}")
    return value


def _set_quiet(value: bool) -> None:
    if value:
        _STATE["verbosity"] = -1


def _set_verbose(value: bool) -> None:
    if value and _STATE["verbosity"] >= 0:
        _STATE["verbosity"] = 1


def _shared_source(
    quiet: bool = typer.Option(False, "--quiet", "-q", callback=_set_quiet, expose_value=False,
                               help="No progress bars or information lines; errors and results only."),
    verbose: bool = typer.Option(False, "--verbose", "-v", callback=_set_verbose, expose_value=False,
                                 help="More detail (and the traceback of an internal error)."),
) -> None:
    """Carrier of the shared options (its click parameters are copied into every command)."""


def _shared_options() -> list:
    t = typer.Typer(add_completion=False)
    t.command()(_shared_source)
    return list(_get_command(t).params)


#: Parameters that name an output (a file or a folder): checked before the command starts.
OUTPUT_PARAMS = frozenset({"out", "overlay", "ply_dir", "snapshot", "record", "report", "csv"})


def _check_outputs(callback):
    @functools.wraps(callback)
    def checked(*args, **kwargs):
        from sitepose.io.results import check_output_parent

        for name, value in kwargs.items():
            if name in OUTPUT_PARAMS and isinstance(value, (Path, PurePath)):
                check_output_parent(value, f"--{name.replace('_', '-')} output")
        return callback(*args, **kwargs)

    checked.__sitepose_checked__ = True
    return checked


def renamed_options(**old_to_new: str):
    """Accept a command's former option names for one release, with a warning: ``@renamed_options(preset="machine")``.

    Stacked under ``@app.command()``; the old spelling (``--preset X`` or ``--preset=X``) is rewritten to the new one
    before the command line is parsed, and a ``warning:`` line on stderr names the new option.
    """
    table = {f"--{k.replace('_', '-')}": f"--{v.replace('_', '-')}" for k, v in old_to_new.items()}

    def mark(callback):
        callback.__sitepose_renamed__ = table
        return callback

    return mark


def _rename_args(args: list[str], table: dict[str, str], command: str) -> list[str]:
    out = []
    for a in args:
        if a == "--":
            out += args[len(out):]
            break
        old, eq, value = a.partition("=")
        if old in table:
            err_console.print(f"warning: {command} {old} is renamed {table[old]}; the old name goes in the next "
                              "release", highlight=False, soft_wrap=True)
            a = table[old] + eq + value
        out.append(a)
    return out


def _inject(cmd) -> None:
    table = getattr(cmd.callback, "__sitepose_renamed__", None)
    if table and not getattr(cmd, "__sitepose_renames__", None):
        parse = cmd.parse_args
        cmd.__sitepose_renames__ = table

        def parse_args(ctx, args):
            return parse(ctx, _rename_args(list(args), table, " ".join(["sitepose", *ctx.command_path.split()[1:]])))

        cmd.parse_args = parse_args
    names = {o for p in cmd.params for o in getattr(p, "opts", [])}
    if not names & {"--quiet", "-q", "--verbose", "-v"}:
        cmd.params.extend(_shared_options())
    if cmd.callback is not None and not getattr(cmd.callback, "__sitepose_checked__", False):
        cmd.callback = _check_outputs(cmd.callback)


def _param_hint(exc: _ce.UsageError, ctx) -> str:
    opt = getattr(exc, "option_name", None)
    if opt:
        return opt
    param = getattr(exc, "param", None)
    if param is not None:
        opts = getattr(param, "opts", None) or []
        if getattr(param, "param_type_name", "") == "option" and opts:
            return max(opts, key=len)
        return str(param.name or "argument").upper()
    hint = getattr(exc, "param_hint", None)
    if isinstance(hint, str) and hint:
        return hint.strip("'\"")
    return ctx.command_path if ctx is not None else "sitepose"


def _usage_message(exc: _ce.UsageError) -> str:
    msg = str(exc.message if hasattr(exc, "message") else exc)
    if type(exc).__name__ == "NoSuchOption":
        poss = getattr(exc, "possibilities", None)
        return "no such option" + (f" (did you mean {', '.join(sorted(poss))}?)" if poss else "")
    if type(exc).__name__ == "MissingParameter":
        return "missing (required)"
    return msg[:1].lower() + msg[1:] if msg[:2] != msg[:2].upper() else msg


class SiteposeGroup(TyperGroup):
    """A command group that turns every failure into one ``error:`` line and adds the shared options."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        for cmd in self.commands.values():
            if not isinstance(cmd, TyperGroup):
                _inject(cmd)

    def add_command(self, cmd: click.Command, name: str | None = None) -> None:
        if not isinstance(cmd, TyperGroup):
            _inject(cmd)
        super().add_command(cmd, name)

    def invoke(self, ctx: click.Context):
        if ctx.parent is None:
            _STATE["verbosity"] = 0
        try:
            return super().invoke(ctx)
        except (_Exit, _Abort, KeyboardInterrupt):
            raise
        except _ce.UsageError as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":
                raise
            sub = exc.ctx or ctx
            path = " ".join(["sitepose", *sub.command_path.split()[1:]])
            hint = _param_hint(exc, sub)
            raise fail(f"{path if hint == sub.command_path else hint}: {_usage_message(exc)} "
                       f"(see '{path} --help')", 2) from None
        except SiteposeError as exc:
            raise fail(str(exc), getattr(exc, "exit_code", 2)) from None
        except ModuleNotFoundError as exc:
            top = (exc.name or "").split(".")[0]
            if top not in EXTRA_OF:
                raise _internal(ctx, exc) from None
            raise fail(f"{_name(ctx)}: needs {top}, which this install lacks: pip install 'sitepose[{EXTRA_OF[top]}]'",
                       2) from None
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError) as exc:
            raise fail(f"{exc.filename or ''}: {exc.strerror or exc}", 2) from None
        except OSError as exc:
            if exc.errno == errno.EPIPE:  # `| head`: the reader left; nothing to say
                _silence_stdout()
                raise typer.Exit(1) from None
            where = f"{exc.filename}: " if exc.filename else ""
            raise fail(f"{where}{exc.strerror or exc}", 1) from None
        except _ce.ClickException:
            raise
        except Exception as exc:  # a bug: still one line, the traceback only with --verbose
            raise _internal(ctx, exc) from None


def _name(ctx: click.Context) -> str:
    return " ".join(["sitepose", *ctx.command_path.split()[1:], ctx.invoked_subcommand or ""]).strip()


def _internal(ctx: click.Context, exc: BaseException) -> typer.Exit:
    """A bug: one line, the traceback only with --verbose."""
    if _STATE["verbosity"] > 0:
        traceback.print_exception(exc)
    return fail(f"{_name(ctx)}: internal error (a bug, please report it with the command line): "
                f"{type(exc).__name__}: {exc}", 1)


def _silence_stdout() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


# The optional third-party packages a command may import when it runs, and the extra that installs each.
EXTRA_OF = {"torch": "nn", "onnx": "nn", "onnxruntime": "nn", "mediapipe": "pose", "cv2": "vision",
            "pupil_apriltags": "markers", "open3d": "lidar", "numba": "lidar", "sklearn": "lidar", "rosbags": "lidar",
            "velodyne_decoder": "lidar", "matplotlib": "report", "av": "video", "aiohttp": "view",
            "pyrender": "render", "trimesh": "render", "ray": "ray"}


def new_app(help_text: str) -> typer.Typer:
    """A typer app with sitepose's error handling, the shared options and no pretty tracebacks."""
    return typer.Typer(help=help_text, cls=SiteposeGroup, no_args_is_help=True, pretty_exceptions_enable=False,
                       add_completion=False)


class _RateColumn(ProgressColumn):
    """Items per second (or seconds per item when slow)."""

    def render(self, task) -> Text:
        speed = task.finished_speed or task.speed
        if not speed:
            return Text("-- /s", style="progress.data.speed")
        return Text(f"{speed:.1f} /s" if speed >= 1 else f"{1 / speed:.1f} s each", style="progress.data.speed")


class _CountColumn(ProgressColumn):
    """``done/total``, or ``done`` when the total is unknown (no ``40/?``)."""

    def __init__(self) -> None:
        super().__init__()
        self._mofn = MofNCompleteColumn()

    def render(self, task) -> Text:
        if task.total is None:
            return Text(f"{int(task.completed)}", style="progress.download")
        return self._mofn.render(task)


def progress(transient: bool = False) -> Progress:
    """The progress bar for long work (on stderr): count of a total where known, percent, rate, elapsed, ETA.

    Silent under ``--quiet``; pass ``total=`` to ``add_task`` whenever the amount of work is known.
    """
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), _CountColumn(), TaskProgressColumn(),
                    _RateColumn(), TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                    console=err_console, transient=transient, disable=_STATE["verbosity"] < 0)
