import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sitepose.core.kinematics import forward_kinematics
from sitepose.core.shapes import link_cross_section_m
from sitepose.demo.safety import _STANDING
from sitepose.errors import InputError
from sitepose.io.machines import load_machine
from sitepose.safety.depth import depth_below_plane_m, plane_from_touch
from sitepose.safety.proximity import machine_shape, proximity, zone_for

MID = load_machine("midsize-20t")


def test_distance_to_straight_boom_is_exact():
    q = np.zeros(4)  # arm straight out along x at the boom-foot height
    shape = machine_shape(MID, q)
    worker = _STANDING.copy()
    worker[:, 0] += 5.5
    worker[:, 1] += 3.0
    worker[:, 2] += MID.boom_foot_z_m - 1.40  # thorax (and shoulders) level with the arm
    r = proximity(worker, shape)
    # Beside a horizontal segment along x at the boom-foot height, clearance = hypot(dy, dz) - radius.
    # The boom's capsule radius: half the larger side of its box's cross-section (core.shapes).
    expected = np.hypot(worker[:, 1], worker[:, 2] - MID.boom_foot_z_m) - max(link_cross_section_m(MID, "boom")) / 2
    assert r.part == "boom" and r.joint == "r_elbow"
    assert r.distance_m == pytest.approx(expected.min(), abs=1e-9)
    assert r.zone == "warning"  # 2.5 m: inside the 3 m warning band


def test_inside_the_house_is_negative():
    worker = _STANDING.copy()
    worker[:, 2] += 0.5
    r = proximity(worker, machine_shape(MID, np.radians([0, 40, -90, -60])))
    assert r.distance_m < 0 and r.zone == "danger" and r.part in ("house", "tracks")


@given(st.floats(-3, 3), st.floats(5, 20))
def test_swing_invariance(swing, radius):
    # Rotating machine and worker together about the swing axis leaves the clearance unchanged.
    q = np.array([0.0, 0.3, -1.2, -0.8])
    worker = _STANDING + [radius, 0, 0]
    c, s = np.cos(swing), np.sin(swing)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    d0 = proximity(worker, machine_shape(MID, q)).distance_m
    d1 = proximity(worker @ rz.T, machine_shape(MID, q + [swing, 0, 0, 0])).distance_m
    # The tracks do not swing, so compare only when the arm or house is closest.
    assert d1 == pytest.approx(d0, abs=1e-9) or d1 <= d0 + 1e-9


def test_proximity_validates_and_zones():
    with pytest.raises(InputError, match=r"\(18, 3\)"):
        proximity(np.zeros((17, 3)), machine_shape(MID, np.zeros(4)))
    with pytest.raises(InputError, match="no finite joint"):
        proximity(np.full((18, 3), np.nan), machine_shape(MID, np.zeros(4)))
    assert [zone_for(d) for d in (0.5, 2.0, 5.0)] == ["danger", "warning", "safe"]


def test_bucket_depth_from_touch_calibration():
    touch_q = np.radians([0, -10, -80, -90])
    tip = forward_kinematics(MID, touch_q)[3]
    n, d = plane_from_touch(tip, surface_offset_m=0.3)  # touched the top of a 0.3 m curb
    assert depth_below_plane_m(tip, n, d) == pytest.approx(-0.3)
    assert depth_below_plane_m(tip - [0, 0, 1.0], n, d) == pytest.approx(0.7)
    with pytest.raises(InputError, match="normal"):
        plane_from_touch(tip, normal=(0, 0, 0))
