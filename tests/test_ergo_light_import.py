"""A bare ``pip install sitepose`` scores REBA: the scoring import pulls in no heavy optional package."""

from __future__ import annotations

import json
import os
import subprocess
import sys

HEAVY = ("torch", "mediapipe", "cv2", "open3d", "onnxruntime", "matplotlib")


def test_score_reba_imports_without_heavy_packages():
    code = ("import json, sys\n"
            "from sitepose.ergonomics import score_reba, RebaInputs, score_rula, RulaInputs\n"
            "r = score_reba(RebaInputs(trunk_flexion_deg=70.0)).score\n"
            f"print(json.dumps({{'score': int(r), 'loaded': [m for m in {HEAVY!r} if m in sys.modules]}}))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["loaded"] == []
    # trunk 70 deg flexion: trunk 4, Table A 3 (neck 1, legs 1), Table B 1, Table C 2
    assert res["score"] == 2
