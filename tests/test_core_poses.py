"""The failure protocol shared by the results (``core.poses.Outcome``), on a toy type and on the keypoint fit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from sitepose.core.camera import PinholeCamera
from sitepose.core.poses import Outcome, jsonable
from sitepose.core.transforms import look_at
from sitepose.io.machines import load_machine
from sitepose.keypoints.kinematic_fit import fit_excavator, keypoints_world


@dataclass(frozen=True)
class _Result(Outcome):
    value_m: float
    reason: str | None = None


def test_truth_is_reason_none():
    assert _Result(1.0)
    assert not _Result(float("nan"), "no tag in view")
    assert not _Result(1.0, "")  # a failure must say why; an empty reason is still no success
    assert jsonable({"reason": _Result(1.0).reason, "v": np.nan}) == {"reason": None, "v": None}
    with pytest.raises(AttributeError, match="reason"):
        bool(type("NoReason", (Outcome,), {})())


def test_kinematic_fit_follows_the_protocol():
    g = load_machine("midsize-20t")
    kw = keypoints_world(g, 0.3, np.deg2rad([30.0, -80.0, -60.0]), np.zeros(3))
    wfc = look_at([9.0, -6.0, 3.0], kw.mean(0))
    cam = PinholeCamera.from_fov(1024, 1024, 60)
    uv = cam.project(wfc.inverse().apply(kw))
    fit = fit_excavator(uv, cam, wfc, g)
    assert fit and fit.reason is None and fit.success and fit.to_dict()["reason"] is None
    uv[1:3] = np.nan
    failed = fit_excavator(uv, cam, wfc, g)
    assert not failed and not failed.success
    assert failed.reason == "only 2 usable keypoints (need 3)" and failed.to_dict()["reason"] == failed.reason
