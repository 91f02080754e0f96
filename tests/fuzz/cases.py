"""Fuzz cases for every CLI command, found by walking the typer app (a new command is covered without an edit).

A command's parameters get roles from their names (``--rig`` is a rig file, ``SOURCE`` a frame source, ``--out``
an output, ...); a case puts one corpus entry into one parameter and valid stand-ins into the others. Outputs get
bad paths (under a file, on /proc, which refuses new files even for root: the stand-in for a read-only mount).
The promised behaviour, checked by :func:`problems`: exit code 0, 1 or 2, no traceback, no internal error, an
``error:`` line naming the fuzzed file when it fails, and a damaged stream that exits 0 saying what it lost.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from typer.main import get_command

from sitepose.cli.main import app

#: What each parameter name holds, for the corpus roles.
ROLE_OF = {"rig": "rig", "machine": "yaml", "context_file": "yaml", "camera": "yaml", "poses": "poses",
           "pred": "poses", "gt": "poses", "train": "coco", "test": "coco", "data": "coco_dir", "markers": "csv",
           "ground": "ground", "source": "frames", "images": "frames", "input": "cloud", "model": "model",
           "init": "model", "machines": "stream", "workers": "workers", "manifest": "yaml", "root": "coco_dir"}
#: Parameters that name an output (and are not inputs even when their name says so).
OUTPUTS = {"out", "overlay", "ply_dir", "snapshot", "record"}
OUTPUT_OVERRIDES = {("ergo", "mocap"): {"poses"}}
#: Valid values for required non-file parameters.
KNOWN_VALUES = {"activity": "lifting", "n": "2"}
#: Commands run in a subprocess (a C library may crash on their inputs, or a run may go long): per command, one
#: runner process in which each case has its own time limit.
SUBPROCESS = {"markers track", "markers calibrate-ground", "ergo video", "keypoints predict", "keypoints train",
              "keypoints evaluate", "ergo train-lifter", "keypoints export", "keypoints imu-compare",
              "scan process"}
#: Commands whose every run does long work even on good input: only their output side is fuzzed by default.
HEAVY = {"demo", "markers sensitivity", "scan evaluate", "synth images", "synth scan", "keypoints imu-compare",
         "keypoints export", "keypoints train"}
CASE_TIMEOUT_S = 60
#: Commands that serve until stopped (their bad inputs are checked by their own tests: tests/test_view_server.py).
SERVERS = {"view"}


@dataclass(frozen=True)
class Case:
    """One run: the command, its arguments, the file it fuzzes (named in the error) and how to run it."""

    id: str
    command: str
    argv: tuple[str, ...]
    fuzzed: str | None
    entry: str
    damaged_stream: bool = False

    @property
    def subprocess(self) -> bool:
        return self.command in SUBPROCESS


def commands() -> dict[str, object]:
    """``{"markers track": click command, ...}`` for every leaf command of the app."""
    out: dict[str, object] = {}

    def walk(group, path):
        for name, cmd in sorted(group.commands.items()):
            if hasattr(cmd, "commands"):
                walk(cmd, [*path, name])
            else:
                out[" ".join([*path, name])] = cmd

    walk(get_command(app), [])
    return out


def _ann(p) -> str:
    t = getattr(p, "type_descriptor", None)
    a = getattr(t, "annotation", None) if t is not None else None
    return str(getattr(a, "__name__", a))


def _is_output(command: str, p) -> bool:
    return p.name in OUTPUTS or p.name in OUTPUT_OVERRIDES.get(tuple(command.split()), set())


def _flag(p) -> str | None:
    opts = getattr(p, "opts", None) or []
    if p.param_type_name == "option":
        return max(opts, key=len)
    return None


def _folder_output(p) -> bool:
    return "folder" in (getattr(p, "help", "") or "").lower()


def _argv(command: str, cmd, values: dict[str, str]) -> list[str]:
    argv = command.split()
    for p in cmd.params:
        if p.name not in values:
            continue
        flag = _flag(p)
        argv += [values[p.name]] if flag is None else [flag, values[p.name]]
    return argv


def _stand_in(command: str, p, valid: dict[str, Path], out_root: Path) -> str | None:
    """A valid value for parameter ``p`` (required ones, and the inputs the case does not fuzz)."""
    if _is_output(command, p):
        name = command.replace(" ", "-")
        return str(out_root / name / ("outdir" if _folder_output(p) else f"{p.name}.jsonl"))
    role = ROLE_OF.get(p.name)
    if role in valid:
        return str(valid[role])
    if p.name in KNOWN_VALUES:
        return KNOWN_VALUES[p.name]
    if not p.required:
        return None
    ann = _ann(p)
    return {"int": "2", "float": "1.0"}.get(ann, "midsize-20t" if role == "yaml" else "x")


def build_cases(entries: dict, valid: dict[str, Path], out_root: Path, *, heavy: bool = False) -> list[Case]:
    """Every (command, parameter, corpus entry) case, and the bad-output cases."""
    blocker = out_root / "a_file"
    cases: list[Case] = []
    for command, cmd in commands().items():
        if command in SERVERS:
            continue
        params = [p for p in cmd.params if p.name not in ("quiet", "verbose", "help")]
        base = {}
        for p in params:
            v = _stand_in(command, p, valid, out_root / "ok")
            if v is not None and p.required:
                base[p.name] = v
        def unmet(skip: str, command=command, params=params) -> bool:
            """A required input other than ``skip`` has no valid stand-in: its error would hide the case's."""
            return any(q.required and q.name != skip and ROLE_OF.get(q.name) and ROLE_OF[q.name] not in valid
                       and not _is_output(command, q) and _ann(q) == "Path" for q in params)

        if command not in HEAVY or heavy:
            for p in params:
                if unmet(p.name):
                    continue
                role = ROLE_OF.get(p.name)
                if role is None or _is_output(command, p) or _ann(p) not in ("Path", "str"):
                    continue
                if role == "ground" and _ann(p) != "Path":
                    continue
                for e in entries.values():
                    if role not in e.roles and "any" not in e.roles:
                        continue
                    values = dict(base)
                    for q in params:  # valid stand-ins for the other inputs this command reads
                        r = ROLE_OF.get(q.name)
                        if q.name != p.name and r in valid and not _is_output(command, q) and _ann(q) == "Path":
                            values[q.name] = str(valid[r])
                        if q.name != p.name and r in valid and q.required and not _is_output(command, q):
                            values[q.name] = str(valid[r])
                    values[p.name] = str(e.path)
                    uniq = out_root / "runs" / f"{command.replace(' ', '-')}-{p.name}-{e.name}"
                    for q in params:
                        if _is_output(command, q) and q.name in values:
                            values[q.name] = str(uniq / Path(values[q.name]).name)
                    cid = f"{command}:{p.name}={e.name}"
                    cases.append(Case(cid, command, tuple(_argv(command, cmd, values)), str(e.path), e.name,
                                      e.damaged_stream))
        for p in params:
            if not _is_output(command, p) or _flag(p) is None or unmet(""):
                continue
            for label, bad in (("under_a_file", blocker / "sub" / "out.jsonl"),
                               ("proc", Path("/proc/sitepose-fuzz/out.jsonl"))):
                values = dict(base)
                values[p.name] = str(bad)
                cid = f"{command}:{p.name}={label}"
                cases.append(Case(cid, command, tuple(_argv(command, cmd, values)), str(bad), label))
    return cases


# -- running ---------------------------------------------------------------------------------------------------------

def run_inprocess(case: Case) -> dict:
    """Run ``case`` through typer's CliRunner in this process."""
    from typer.testing import CliRunner

    res = CliRunner().invoke(app, list(case.argv))
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        import traceback

        tb = "".join(traceback.format_exception(res.exception))
        return {"rc": 1, "out": res.output + "\nTraceback (escaped the CLI)\n" + tb}
    return {"rc": res.exit_code, "out": res.output}


RUNNER = r"""
import json, signal, sys
sys.setrecursionlimit(10000)
from cases_runtime import run_one
for line in sys.stdin:
    case = json.loads(line)
    print("START " + case["id"], flush=True)
    def alarm(*_):
        raise TimeoutError("case time limit")
    signal.signal(signal.SIGALRM, alarm)
    signal.alarm(case["timeout"])
    try:
        r = run_one(case["argv"])
    except TimeoutError:
        r = {"rc": 124, "out": "timed out"}
    signal.alarm(0)
    print("RESULT " + json.dumps({"id": case["id"], **r}), flush=True)
"""

RUNTIME = r"""
def run_one(argv):
    from typer.testing import CliRunner
    from sitepose.cli.main import app
    res = CliRunner().invoke(app, list(argv))
    out = res.output
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        import traceback
        if isinstance(res.exception, TimeoutError):
            raise res.exception
        out += "\nTraceback (escaped the CLI)\n" + "".join(traceback.format_exception(res.exception))
        return {"rc": 1, "out": out}
    return {"rc": res.exit_code, "out": out}
"""


def run_batch(cases: list[Case], workdir: Path, timeout_s: int = CASE_TIMEOUT_S) -> dict[str, dict]:
    """Run ``cases`` in runner subprocesses (restarted after a crash); ``{id: {"rc", "out"}}``.

    A case that kills its process gets the process's exit code (negative: the signal, as 128 + n).
    """
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "cases_runtime.py").write_text(RUNTIME)
    (workdir / "runner.py").write_text(RUNNER)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(workdir), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1"}
    results: dict[str, dict] = {}
    todo = list(cases)
    while todo:
        payload = "".join(json.dumps({"id": c.id, "argv": list(c.argv), "timeout": timeout_s}) + "\n" for c in todo)
        proc = subprocess.run([sys.executable, str(workdir / "runner.py")], input=payload, capture_output=True,
                              text=True, env=env, timeout=timeout_s * len(todo) + 120)
        started = None
        for line in proc.stdout.splitlines():
            if line.startswith("START "):
                started = line[6:]
            elif line.startswith("RESULT "):
                r = json.loads(line[7:])
                results[r.pop("id")] = r
                started = None
        before = len(todo)
        if started is not None:  # the process died in this case
            rc = proc.returncode
            results[started] = {"rc": 128 - rc if rc < 0 else rc, "out": proc.stderr[-3000:]}
        todo = [c for c in todo if c.id not in results]
        if len(todo) == before:  # died between cases, twice in a row: give up on the rest, say why
            for c in todo:
                results[c.id] = {"rc": proc.returncode, "out": "runner died between cases\n" + proc.stderr[-3000:]}
            todo = []
    return results


def problems(case: Case, result: dict) -> list[str]:
    """What is wrong with ``result`` against the promise (empty: the case passes)."""
    rc, out = result["rc"], result["out"]
    bad = []
    if rc not in (0, 1, 2):
        bad.append(f"exit code {rc}" + (" (timed out)" if rc == 124 else " (crash)" if rc >= 128 else ""))
    if "Traceback" in out:
        bad.append("traceback")
    if "internal error" in out:
        bad.append("internal error: " + next(line for line in out.splitlines() if "internal error" in line)[:200])
    if rc in (1, 2):
        errs = [line for line in out.splitlines() if line.startswith("error: ")]
        if not errs:
            bad.append("no 'error:' line")
        elif case.fuzzed and not any(case.fuzzed in e or Path(case.fuzzed).name in e for e in errs):
            bad.append(f"error line does not name the file: {errs[0][:200]}")
    if rc == 0 and case.damaged_stream and "lost" not in out:
        bad.append("exit 0 on a damaged stream without saying what was lost")
    return bad
