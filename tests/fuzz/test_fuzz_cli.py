"""Every CLI command on the fuzz corpus: exit 0, 1 or 2, no traceback, one ``error:`` line naming the file.

The default run (``make test``) takes a core subset of the corpus (``CORE``) on every command, in process through
typer's runner, and in one crash-safe runner subprocess for the commands that may crash a C library or run long
(``cases.SUBPROCESS``). Set
``SITEPOSE_FUZZ=long`` (``make fuzz``) for every entry on every command, the heavy commands included.
Known failures of other stages are ``xfail(strict=True)`` with the command named: fixing one turns it into an
XPASS failure, so the mark must then go.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

from . import cases as C
from . import corpus

LONG = os.environ.get("SITEPOSE_FUZZ", "") == "long"

#: The entries the default run uses (the full run, SITEPOSE_FUZZ=long, uses them all): per role, the ones that
#: found distinct failures in the sweep.
CORE = {"missing.yaml", "random.bin",  # any file
        "bomb.yaml", "deep.yaml", "rig_nan.yaml", "rig_decimate.yaml", "machine_huge_links.yaml",  # configs
        "json_truncated.json", "json_nan.json", "poses_string_frame.json", "poses_collapsed.json",  # poses
        "coco_short_keypoints.json", "coco_string_bbox.json", "coco_dir_short", "coco_dir_missing_image",
        "img_1x1.png", "img_1x8000.png", "img_header_lie.png", "video_corrupt_middle.mp4",  # frames
        "cloud_nan.pcd", "cloud_zero.pcd", "cloud_header_lie.pcd", "cloud_truncated.ply", "short_udp.pcap",
        "model_random.onnx", "mocap_text_values.csv",
        "under_a_file", "proc"}  # outputs

#: The subprocess commands get fewer entries by default (each case there costs a model load or a C library run).
SUB_CORE = {"random.bin", "bomb.yaml", "img_1x1.png", "video_corrupt_middle.mp4", "cloud_header_lie.pcd",
            "short_udp.pcap", "coco_dir_short", "model_random.onnx", "under_a_file", "proc"}

_UNI = "internal error: UnicodeDecodeError on a binary file (read it with sitepose.io.config.load_yaml_file)"
_DEEP = "internal error: RecursionError on a YAML nested 10,000 deep (use sitepose.io.config.load_yaml_file)"
#: Known failures in other stages' commands, by case id (measured with this suite on 2026-12-18), each with the
#: problem seen. The stage owner fixes the command and removes the line (strict: a fixed case fails until then).
KNOWN: dict[str, str] = {
}

#: Cases kept out of the default run: they crash the process (each crash costs a runner restart). They stay in
#: ``SITEPOSE_FUZZ=long``, where they fail until fixed.
SLOW_OR_CRASHING: dict[str, str] = {
}

_ROOT = Path(tempfile.mkdtemp(prefix="sitepose-fuzz-"))
atexit.register(shutil.rmtree, _ROOT, True)
_ENTRIES = corpus.build(_ROOT / "corpus")
_VALID = corpus.valid_inputs(_ROOT / "valid")
(_ROOT / "out").mkdir()
(_ROOT / "out" / "a_file").write_text("a file where a folder is needed\n")
_ALL = C.build_cases(_ENTRIES, _VALID, _ROOT / "out", heavy=LONG)


def _selected(case: C.Case) -> bool:
    if LONG:
        return True
    if case.id in SLOW_OR_CRASHING:
        return False
    return case.entry in (SUB_CORE if case.subprocess else CORE)


CASES = [c for c in _ALL if _selected(c)]
_SUB_RESULTS: dict[str, dict] = {}


def _result(case: C.Case) -> dict:
    if not case.subprocess:
        return C.run_inprocess(case)
    if case.id not in _SUB_RESULTS:
        batch = [c for c in CASES if c.subprocess and c.id not in _SUB_RESULTS]
        _SUB_RESULTS.update(C.run_batch(batch, _ROOT / "runner"))
    return _SUB_RESULTS[case.id]


def _param(case: C.Case):
    marks = [pytest.mark.xfail(strict=True, reason=f"{case.command}: {KNOWN[case.id]}")] if case.id in KNOWN else []
    return pytest.param(case, id=case.id, marks=marks)


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_command_on_bad_input(case: C.Case) -> None:
    result = _result(case)
    bad = C.problems(case, result)
    assert not bad, f"{' '.join(case.argv)}\n-> rc {result['rc']}: {bad}\n{result['out'][-1500:]}"


def test_every_command_is_fuzzed() -> None:
    """A new command is enumerated from the app and gets at least its output side fuzzed or its inputs."""
    fuzzed = {c.command for c in _ALL}
    no_files = {name for name, cmd in C.commands().items()
                if not any(C.ROLE_OF.get(p.name) or p.name in C.OUTPUTS for p in cmd.params)}
    assert set(C.commands()) - no_files - C.SERVERS <= fuzzed
    assert no_files <= {"ergo activities", "machine list"}, no_files


def test_corpus_is_deterministic(tmp_path) -> None:
    again = corpus.build(tmp_path)
    for name, e in _ENTRIES.items():
        if e.path.is_file() and not name.startswith("video_"):  # x264 output may vary with threads
            assert again[name].path.read_bytes() == e.path.read_bytes(), name
