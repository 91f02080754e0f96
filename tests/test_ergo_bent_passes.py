"""The bent passes of the MediaPipe backend (``bent_passes``): the passes' geometry, the mask criterion, and a
rendered deeply bent worker whose legs the plain pass folds onto the torso."""

import numpy as np
import pytest

from sitepose.core.skeleton import BONES, JOINTS
from sitepose.ergonomics.backends.mediapipe import (
    BENT_PASSES,
    crop_pass,
    mask_to_skeleton_px,
    pass_to_crop,
    trunk_from_vertical_deg,
)

LEGS = [JOINTS.index(n) for n in ("r_knee", "r_ankle", "l_knee", "l_ankle")]


def _held_out(name, seed, az_deg, n):
    """The first ``n`` frames of the lifter benchmark's held-out clip of ``name`` seen from ``az_deg``
    (:func:`sitepose.studies.lifter_training.test_clips`' draw ``seed``) and their true 2D joints."""
    from sitepose.studies.lifter_training import FOCAL_PX, HEIGHT_PX, WIDTH_PX, camera, project
    from sitepose.synthetic.workers import activity_motion, pose_skeleton, render_worker_frames

    m = activity_motion(name, 8, fps=30.0, rng=seed, jitter_deg=3.0)
    m.params["yaw_deg"][:] = 0.0
    j = pose_skeleton(m.params)[:n]
    eye, target = camera(az_deg, 4.5, 1.3)
    frames = render_worker_frames(j, eye_m=eye, target_m=target, width_px=WIDTH_PX, height_px=HEIGHT_PX,
                                  focal_px=FOCAL_PX)
    return frames, project(j, eye, target)[0]


@pytest.mark.parametrize("kind", ("plain", *BENT_PASSES))
def test_a_pass_maps_back_onto_the_plain_crop(kind):
    # a pixel marked in the crop, found in the pass's image, maps back onto itself (pixel centres, normalised)
    size, rng = 64, np.random.default_rng(0)
    xy = rng.integers(0, size, (33, 2))
    seen = []
    for x, y in xy:
        crop = np.zeros((size, size), np.uint8)
        crop[y, x] = 1
        v, u = np.argwhere(crop_pass(crop, kind))[0]
        seen.append(((u + 0.5) / size, (v + 0.5) / size))
    world = rng.normal(size=(33, 3))
    back, w, vis = pass_to_crop(kind, seen, world, np.arange(33.0))
    if kind == "mirror":  # left and right swap back: the left shoulder (11) is the pass's right (12)
        assert vis[11] == 12 and vis[12] == 11 and vis[0] == 0 and vis[1] == 4
        xy, world = xy[vis.astype(int)], world[vis.astype(int)]
    np.testing.assert_allclose(back * size - 0.5, xy, atol=1e-9)
    # the world landmarks turn and mirror with the image: x right and y down, as the image's axes
    if kind == "plain":
        np.testing.assert_allclose(w, world)
    else:
        j = {"mirror": (0, 1), "cw": (1, 0), "ccw": (1, 0)}[kind]
        np.testing.assert_allclose(np.abs(w[:, :2]), np.abs(world[:, j]))
        np.testing.assert_allclose(w[:, 2], world[:, 2])
    with pytest.raises(ValueError, match="pass"):
        crop_pass(np.zeros((4, 4)), "flip")


def test_trunk_angle_and_mask_distance_exact():
    lm = np.zeros((33, 2))
    lm[[23, 24]] = (50.0, 50.0)
    lm[[11, 12]] = (50.0, 20.0)                      # shoulders straight above the hips
    assert trunk_from_vertical_deg(lm) == pytest.approx(0.0)
    lm[[11, 12]] = (80.0, 50.0)                      # the trunk level: bent 90 deg
    assert trunk_from_vertical_deg(lm) == pytest.approx(90.0)
    # every bone on the column x = 10 of a 128 px crop; a mask of the column x = 10 + d is d px from the skeleton
    kp = np.column_stack([np.full(18, 10.0), np.linspace(20, 100, 18)])
    assert all(abs(kp[a, 0] - kp[b, 0]) == 0 for a, b in BONES)
    for d in (0, 5, 30):
        mask = np.zeros((128, 128))
        mask[30:90, 10 + d] = 1.0
        assert mask_to_skeleton_px(kp, mask) == pytest.approx(d, abs=0.05 * d + 1e-6)
    assert mask_to_skeleton_px(kp, np.zeros((128, 128))) == np.inf


@pytest.mark.parametrize(("name", "seed"), [("drilling_bent_over", 719155818), ("tying_rebar", 480577143)])
def test_bent_passes_unfold_the_legs_of_a_rendered_bent_worker(name, seed):
    # the benchmark's held-out clip of the activity seen from 45 deg (sitepose.studies.lifter_training.test_clips),
    # frame 0: the plain pass folds the legs onto the torso (measured 42-121 px off), the bent passes find them
    # (1-9 px)
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend

    frames, truth = _held_out(name, seed, 45.0, 1)
    image, truth = frames[0], truth[0]
    err = {}
    for on in (False, True):
        backend = MediaPipeBackend(max_people=1, bent_passes=on)
        try:
            people = backend(image)
        finally:
            backend.close()
        assert len(people) == 1
        err[on] = np.linalg.norm(people[0].keypoints_pred_px[LEGS] - truth[LEGS], axis=1)
    assert err[False].mean() > 40.0 and err[False].max() > 90.0
    assert err[True].max() < 20.0


def test_the_passes_side_by_side_answer_as_one_after_another():
    # the three extra passes of a bent frame run on threads, each its own BlazePose graph: the answers over a clip
    # (tracking state included) equal those of the passes run one after another
    from concurrent.futures import ThreadPoolExecutor

    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend

    class InTurn:
        def map(self, f, items):
            return [f(x) for x in items]

        def shutdown(self):
            pass

    frames, _ = _held_out("drilling_bent_over", 719155818, 45.0, 4)
    answers = {}
    for threaded in (True, False):
        backend = MediaPipeBackend(max_people=1)
        if not threaded:
            backend._threads = InTurn()
        try:
            answers[threaded] = [backend(f)[0].landmarks_px for f in frames]
            assert isinstance(backend._threads, ThreadPoolExecutor if threaded else InTurn)
        finally:
            backend.close()
    np.testing.assert_array_equal(np.stack(answers[True]), np.stack(answers[False]))


def test_a_bent_workers_wider_crop_keeps_the_legs_in_view():
    # the held-out clip of rebar tying seen from 225 deg: the landmarks fold the legs onto the torso at frame 0, and
    # a crop about them (half-side 0.65) cuts the feet off in the frames after (legs measured 45-58 px off); the bent
    # person's crop (bent_margin, 1.1) holds them and the legs come right from frame 1 (7-9 px)
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend

    frames, truth = _held_out("tying_rebar", 1222783484, 225.0, 4)
    err = {}
    for margin in (None, 1.1):
        backend = MediaPipeBackend(max_people=1, bent_margin=margin)
        try:
            err[margin] = [np.linalg.norm(backend(f)[0].keypoints_pred_px[LEGS] - t[LEGS], axis=1).mean()
                           for f, t in zip(frames, truth, strict=True)][1:]
        finally:
            backend.close()
    assert MediaPipeBackend.bent_margin == 1.1
    assert max(err[1.1]) < 25.0
    assert np.mean(err[None]) > 30.0
