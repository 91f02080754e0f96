"""Every benchmark script answers ``--help`` without running, and names where its JSON goes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).parent.parent / "benchmarks"
SCRIPTS = sorted(p for p in BENCH.glob("*.py") if not p.name.startswith("_"))


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_help_runs_nothing_and_names_out(script):
    results = {p: p.stat().st_mtime_ns for p in (BENCH / "results").glob("*.json")}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120,
                         env=env, cwd=BENCH.parent)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.startswith("usage:") and "--out" in res.stdout
    assert {p: p.stat().st_mtime_ns for p in (BENCH / "results").glob("*.json")} == results
