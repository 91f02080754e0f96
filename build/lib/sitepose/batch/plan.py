"""From a manifest to tasks: expand each job's inputs, check its options against the command, name the outputs."""

from __future__ import annotations

import glob
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from sitepose.batch.manifest import Job, Manifest
from sitepose.batch.stages import Stage, click_command, get_stage
from sitepose.errors import InputError

__all__ = ["Task", "expand_inputs", "plan_tasks"]


@dataclass(frozen=True)
class Task:
    """One command run: ``args`` are the words after ``sitepose`` (absolute paths) without ``--out``."""

    task_id: str
    job: str
    stage: str
    inputs: tuple[str, ...]
    args: tuple[str, ...]
    out_dir: str
    out_name: str
    option_files: tuple[str, ...]
    timeout_s: float | None
    retries: int

    @property
    def output(self) -> Path:
        return Path(self.out_dir) / self.out_name

    def to_dict(self) -> dict:
        return asdict(self)


def _is_glob(text: str) -> bool:
    return any(c in text for c in "*?[")


def expand_inputs(entry: str, base: Path, stage: Stage, where: str) -> list[Path]:
    """The inputs one manifest entry names, sorted.

    A glob gives its matches as they are (a matched folder is one input: an image folder, a folder of clouds, a
    ROS 2 bag); a folder gives its files with the stage's extensions, or itself when it has none and the stage
    reads a folder as one source; a file gives itself. An entry that names nothing is an error.
    """
    full = entry if Path(entry).is_absolute() else str(base / entry)
    if _is_glob(entry):
        found = sorted(Path(p) for p in glob.glob(full, recursive=True) if not Path(p).name.startswith("."))
        if not found:
            raise InputError(f"{where}: {entry!r} matches nothing")
        return [p.resolve() for p in found]
    p = Path(full)
    if p.is_dir():
        files = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in stage.extensions
                       and not q.name.startswith("."))
        if files:
            return [q.resolve() for q in files]
        if stage.source_folder:
            return [p.resolve()]
        raise InputError(f"{where}: folder {entry!r} has no {'/'.join(stage.extensions)} files")
    if not p.exists():
        raise InputError(f"{where}: {entry!r}: no such file or folder")
    return [p.resolve()]


def _stem(p: Path) -> str:
    return p.name if p.is_dir() else p.stem


def _option_args(cmd, options: dict[str, Any], base: Path, stage: Stage, where: str) -> tuple[list[str], list[str]]:
    """The command-line words for a job's options, and the files they name (resolved against ``base``)."""
    params = {p.name: p for p in cmd.params if getattr(p, "param_type_name", None) == "option"}
    args, files = [], []
    for key, value in sorted(options.items()):   # sorted: the key does not depend on the manifest's order
        name = key.lstrip("-").replace("-", "_")
        if name == "out" or name in stage.extra_outputs:
            raise InputError(f"{where}.{key}: the batch names the output itself; "
                             f"option {key!r} is not accepted in a manifest")
        p = params.get(name)
        if p is None:
            raise InputError(f"{where}.{key}: no such option of `sitepose {' '.join(stage.command)}`; "
                             f"expected one of {', '.join(sorted(params))}")
        values = value if (p.multiple and isinstance(value, list)) else [value]
        for v in values:
            if p.is_flag:
                if not isinstance(v, bool):
                    raise InputError(f"{where}.{key}: expected true or false, got {v!r}")
                if v:
                    args.append(p.opts[0])
                elif p.secondary_opts:
                    args.append(p.secondary_opts[0])
                continue
            if v is None or isinstance(v, dict | list):
                raise InputError(f"{where}.{key}: expected a single value, got {v!r}")
            text = str(v).lower() if isinstance(v, bool) else str(v)
            cand = Path(text) if Path(text).is_absolute() else base / text
            # A Path option, or a name-or-file option (machine: a preset or a YAML) given a file that exists.
            if _is_path(p) or (text and ("/" in text or Path(text).suffix) and cand.is_file()):
                if cand.exists():
                    files.append(str(cand.resolve()))
                text = str(cand.resolve())
            args += [p.opts[0], text]
    return args, files


def _is_path(param) -> bool:
    import typing

    ann = getattr(getattr(param, "type_descriptor", None), "annotation", None)
    return ann is Path or Path in typing.get_args(ann)


def _check_parse(cmd, args: list[str], where: str) -> None:
    """Let the command's own parser check the option values (types, ranges) before anything runs."""
    import typer
    from typer._click.exceptions import ClickException

    try:
        cmd.make_context(cmd.name or "sitepose", list(args), resilient_parsing=False)
    except typer.Exit:
        pass
    except ClickException as exc:
        raise InputError(f"{where}: {' '.join(exc.format_message().split())}") from None


def plan_tasks(m: Manifest) -> list[Task]:
    """Every task of the manifest, in job order; each output path is named by one task only."""
    src = str(m.path) if m.path else "manifest"
    tasks: list[Task] = []
    names: set[str] = set()
    seen_out: dict[str, str] = {}
    for j, job in enumerate(m.jobs):
        where = f"{src}: jobs[{j}]"
        try:
            stage = get_stage(job.stage)
        except InputError as exc:
            raise InputError(f"{where}.stage: {exc}") from None
        cmd = click_command(stage)
        if cmd is None:
            raise InputError(f"{where}.stage: `sitepose {' '.join(stage.command)}` is not available in this "
                             f"sitepose installation")
        name = job.name or "-".join(stage.command)
        if name in names:
            raise InputError(f"{where}.name: {name!r} is used by an earlier job; give each job its own name")
        names.add(name)
        opt_args, opt_files = _option_args(cmd, job.options, m.base, stage, f"{where}.options")
        for groups in _input_groups(job, m.base, stage, where):
            out_name = stage.output_name(_stem(groups[0]))
            task_id = f"{name}/{out_name}"
            if task_id in seen_out:
                raise InputError(f"{where}.inputs: {seen_out[task_id]} and {groups[0]} both give the output "
                                 f"{task_id}; split them into two jobs")
            seen_out[task_id] = str(groups[0])
            args = [*stage.command, *(str(g) for g in groups), *opt_args]
            _check_parse(cmd, [*(str(g) for g in groups), *opt_args, "--out", out_name], f"{where}.options")
            tasks.append(Task(task_id, name, stage.name, tuple(str(g) for g in groups), tuple(args),
                              str(m.root / name), out_name, tuple(opt_files),
                              job.timeout_s if job.timeout_s is not None else m.timeout_s,
                              job.retries if job.retries is not None else m.retries))
    return tasks


def _input_groups(job: Job, base: Path, stage: Stage, where: str) -> list[list[Path]]:
    groups = []
    for k, entry in enumerate(job.inputs):
        w = f"{where}.inputs[{k}]"
        if len(stage.inputs) == 1:
            if not isinstance(entry, str):
                raise InputError(f"{w}: expected a file, folder or glob, got a mapping")
            groups += [[p] for p in expand_inputs(entry, base, stage, w)]
            continue
        if not isinstance(entry, dict) or set(entry) != set(stage.inputs):
            raise InputError(f"{w}: stage {stage.name!r} takes a mapping with keys {', '.join(stage.inputs)}")
        paths = []
        for key in stage.inputs:
            found = expand_inputs(entry[key], base, stage, f"{w}.{key}")
            if len(found) != 1:
                raise InputError(f"{w}.{key}: must name one file, {entry[key]!r} gives {len(found)}")
            paths.append(found[0])
        groups.append(paths)
    return groups
