"""The rendered worker's dressing: a face on the front of the head and hair on its back, whatever the heading."""

import numpy as np
import pytest

from sitepose.core.skeleton import JOINTS
from sitepose.synthetic.workers import activity_motion, pose_skeleton, worker_meshes


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, 160.0, -120.0])
def test_the_face_looks_the_way_the_body_faces(yaw_deg):
    m = activity_motion("pushing", 1, rng=0)
    m.params["yaw_deg"][:] = yaw_deg
    j = pose_skeleton(m.params)[0]
    left = j[JOINTS.index("l_hip")] - j[JOINTS.index("r_hip")]
    fwd = np.cross(left, [0.0, 0.0, 1.0])
    fwd /= np.linalg.norm(fwd)
    # the body faces its yaw (0 deg: +x), as the boots are drawn
    assert fwd @ [np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg)), 0.0] > 0.7
    head, hair, eye_a, eye_b, nose = worker_meshes(j)[:5]
    centre = head.vertices.mean(0)
    assert (nose.vertices.mean(0) - centre) @ fwd > 0.08
    assert min((e.vertices.mean(0) - centre) @ fwd for e in (eye_a, eye_b)) > 0.05
    assert (hair.vertices.mean(0) - centre) @ fwd < -0.02
