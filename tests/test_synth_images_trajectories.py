"""Motion: dig cycles and random poses stay within joint limits and look like digging."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitepose.core.kinematics import forward_kinematics
from sitepose.errors import InputError
from sitepose.io.machines import load_machine, preset_names
from sitepose.synthetic.trajectories import dig_cycle, pose_is_plausible, random_pose, sample_pose


@settings(max_examples=15)
@given(preset=st.sampled_from(preset_names()), seed=st.integers(0, 10_000))
def test_cycles_and_poses_respect_limits(preset, seed):
    g = load_machine(preset)
    q = dig_cycle(g, 50, seed)
    assert q.shape == (50, 4)
    assert np.all(g.limits.contains(q))
    p = sample_pose(g, seed, min_z_m=-1.5)
    assert pose_is_plausible(g, p, -1.5)
    assert pose_is_plausible(g, random_pose(g, seed + 1), -1.5)


def test_cycle_digs_low_dumps_high_and_swings_back():
    g = load_machine("midsize-20t")
    q = dig_cycle(g, 140, 3, swing_to_dump_deg=90.0, jitter=0.0)
    tip_z = forward_kinematics(g, q)[:, 3, 2]
    phase = len(q) // 7  # seven key poses, 20 frames each
    assert tip_z[phase] < 1.0                    # digging: bucket tip at or below ground level
    assert tip_z[5 * phase] > tip_z[phase] + 3.0  # dumping: far higher
    dswing = np.degrees((q[4 * phase, 0] - q[0, 0] + np.pi) % (2 * np.pi) - np.pi)
    assert dswing == pytest.approx(90.0, abs=1e-6)
    # the cycle closes: the last frame is near the first
    assert np.degrees(np.max(np.abs(q[-1, 1:] - q[0, 1:]))) < 8.0
    # motion is smooth: at 100 frames a phase no joint moves more than 3 deg a frame (smooth-step, slope <= 1.5)
    fine = dig_cycle(g, 700, 3, swing_to_dump_deg=90.0, jitter=0.0)
    d = np.abs((np.diff(fine, axis=0) + np.pi) % (2 * np.pi) - np.pi)
    assert np.degrees(d.max()) < 3.0


def test_same_seed_same_motion_and_bad_input():
    g = load_machine("backhoe")
    assert np.array_equal(dig_cycle(g, 30, 5), dig_cycle(g, 30, 5))
    assert not np.array_equal(dig_cycle(g, 30, 5), dig_cycle(g, 30, 6))
    with pytest.raises(InputError, match="n_frames"):
        dig_cycle(g, 1)
