"""Joints not seen: no angle uses them, they are named, and the true score lies in the reported best..worst range."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sitepose.core.skeleton import JOINTS
from sitepose.ergonomics.joint_angles import ErgoContext, measure_angles
from sitepose.ergonomics.scoring import score_joints
from sitepose.synthetic.workers import ACTIVITIES, activity_motion

_NAMES = sorted(ACTIVITIES)
_POSES = np.concatenate([activity_motion(n, 4, rng=k).joints_m for k, n in enumerate(_NAMES)])


@settings(max_examples=60, deadline=None, derandomize=True)
@given(i=st.integers(0, len(_POSES) - 1), hidden=st.sets(st.sampled_from(JOINTS), min_size=1, max_size=10),
       load=st.sampled_from([0.0, 7.0, 12.0]), static=st.booleans())
def test_true_score_lies_in_the_range_over_unseen_joints(i, hidden, load, static):
    full = _POSES[i]
    masked = full.copy()
    masked[[JOINTS.index(n) for n in hidden]] = np.nan
    ctx = ErgoContext(load_kg=load, static_over_1min=static)
    truth = score_joints(full, ctx).record(0)
    seen = score_joints(masked, ctx).record(0)
    for method in ("reba", "rula"):
        for side in ("left", "right"):
            s, t = seen[method][side], truth[method][side]
            assert s["score_best"] <= t["score"] <= s["score_worst"] == s["score"]
        assert seen[method]["score_best"] <= truth[method]["score"] <= seen[method]["score"]
    # every angle that needs a hidden joint is null and named; every other angle is exactly the full pose's
    meas_full, meas = truth["angles"]["measured"], seen["angles"]["measured"]
    for k, v in meas.items():
        if v is None:
            assert k in seen["angles"]["not_observed"]
        else:
            assert v == meas_full[k]


def test_a_hidden_joint_moves_no_angle_that_does_not_need_it():
    j = _POSES[5].copy()
    j[JOINTS.index("l_knee")] = [50.0, -40.0, -3.0]  # a wild guess of an unseen knee ...
    guessed = measure_angles(j)
    j[JOINTS.index("l_knee")] = np.nan              # ... and the knee marked unseen
    unseen = measure_angles(j)
    ref = measure_angles(_POSES[5])
    changed = {k for k in ref if not np.isclose(guessed[k], ref[k], equal_nan=True)}
    nan = {k for k in unseen if np.isnan(unseen[k])}
    assert changed == nan == {"l_knee_flexion_deg", "knee_above_ankle_m"}


def test_all_seen_gives_one_score_and_no_assumed_input():
    r = score_joints(_POSES[:8], ErgoContext())
    for i in range(8):
        rec = r.record(i)
        for m in ("reba", "rula"):
            assert rec[m]["assumed"] == [] and rec[m]["score_best"] == rec[m]["score"] == rec[m]["score_worst"]


def test_head_and_shoulders_only_names_the_legs_and_trunk():
    j = _POSES[0].copy()
    for n in ("r_hip", "l_hip", "pelvis", "r_knee", "r_ankle", "l_knee", "l_ankle"):
        j[JOINTS.index(n)] = np.nan
    rec = score_joints(j, ErgoContext()).record(0)
    nobs = set(rec["angles"]["not_observed"])
    assert {"l_knee_flexion_deg", "r_knee_flexion_deg", "legs_bilateral", "trunk_flexion_deg"} <= nobs
    assert rec["angles"]["measured"]["l_knee_flexion_deg"] is None
    # nothing of the legs was measured, so the range spans the legs' whole table: best 1, worst 4
    assert rec["reba"]["left"]["legs"] == 4
    assert rec["reba"]["score_best"] < rec["reba"]["score"]
