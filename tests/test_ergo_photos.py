"""Real photographs (tests/data/ergo/photos, sources in tests/data/README.md): every visible person is found,
including people cut by each image border, and no score uses a joint that was not seen."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from sitepose.core.skeleton import JOINTS
from sitepose.ergonomics.scoring import score_joints

cv2 = pytest.importorskip("cv2")
pytest.importorskip("mediapipe")

from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend, clip_box, padded_crop  # noqa: E402

PHOTOS = Path(__file__).parent / "data" / "ergo" / "photos"
# Hand-drawn boxes (x0, y0, x1, y1 px) of the people in the photos, read off the images by eye.
PEOPLE = {
    # baseball: the batter, the umpire, the catcher crouched behind him (CenterNet's box, BlazePose sees only the
    # umpire there), and the on-deck batter cut at the left border (CenterNet's box reaching past it)
    "COCO_val2014_000000000192.jpg": [(270, 195, 375, 410), (365, 270, 475, 480), (440, 210, 520, 465),
                                      (0, 270, 50, 480)],
    "COCO_val2014_000000000241.jpg": [(15, 280, 215, 600),    # man sitting on the left
                                      (150, 5, 310, 640),     # man standing in the middle (legs cut at the bottom)
                                      (280, 280, 420, 540)],  # woman sitting on the right
    # a square in New York: a man with a backpack in front, and small people by a food truck (15 % of the height)
    "COCO_val2014_000000000257.jpg": [(135, 340, 230, 480),   # man with a backpack and a pram
                                      (284, 332, 312, 415),   # woman in a red top
                                      (313, 328, 340, 412)],  # man in a black shirt beside her
    "COCO_val2014_000000000294.jpg": [(20, 100, 360, 427)],   # man in a kitchen, a hand raised (no person on it)
    "COCO_val2014_000000000328.jpg": [(45, 65, 265, 420),     # three men seated side by side, bent forward
                                      (200, 90, 400, 470),
                                      (340, 60, 590, 490)],
    "COCO_val2014_000000000338.jpg": [(330, 140, 420, 327),   # man in a cap (cut at the bottom)
                                      (440, 170, 500, 325)],  # woman at the door
    # a baseball field from the stands (640 x 218): the pitcher, the batter and the catcher, 40-50 px tall, and three
    # fielders in the outfield, 25-45 px tall
    "COCO_val2014_000000000357.jpg": [(65, 70, 100, 132), (525, 112, 562, 192), (560, 152, 598, 200),
                                      (204, 14, 236, 58), (265, 10, 300, 58), (365, 18, 396, 56)],
    # a close-up cut at the bottom: his head fills a third of the image, his body lies below it
    "COCO_val2014_000000000395.jpg": [(120, 140, 550, 580),   # man in red on the phone
                                      (0, 205, 85, 490),      # man walking behind him at the left, blurred
                                      (78, 262, 162, 485),    # boy in stripes behind him, blurred
                                      (555, 195, 640, 580)],  # man cut at the right border, blurred
    "COCO_val2014_000000000459.jpg": [(20, 80, 516, 640)],    # man in a suit, a camera in his hand at the border
    "COCO_val2014_000000000474.jpg": [(40, 110, 280, 460)],   # boy bent forward, catching
    "COCO_val2014_000000000536.jpg": [(85, 65, 185, 336),     # three women seated, cut at the bottom
                                      (170, 80, 280, 336),
                                      (300, 130, 430, 336)],
    "COCO_val2014_000000000564.jpg": [(230, 330, 380, 620),   # tennis player
                                      (440, 195, 520, 300)],  # spectator seated in the stands, cut at the right
    # two men in front of a bus (downscaled to 640 px), and a person cut at the right border, face out of the image
    # (BlazePose's detector needs a face; CenterNet's box reaches past the border); not listed: a sliver of one at
    # the left border
    "bus.jpg": [(45, 315, 195, 710), (178, 320, 272, 680), (525, 300, 640, 700)],
    "grace_hopper.jpg": [(40, 20, 480, 600)],                 # head-and-shoulders portrait, cut at the bottom
    "zidane.jpg": [(50, 150, 320, 360), (360, 20, 575, 360)],  # two men cut at the bottom (downscaled to 640 px)
}
# Regions of real people that are not required (too small, blurred, behind others, mostly outside the image), shared
# with benchmarks/ergonomics_photos.py: a person found there is no false person.
ALSO_REAL = {k: [tuple(b) for b in v]
             for k, v in json.loads((PHOTOS / "people.json").read_text())["also_real"].items()}


def _match(found, refs) -> list:
    """For each reference box, the found person whose box centre lies inside it (each found person used once, the
    smallest reference box first); None where nobody was found."""
    free, out = list(range(len(found))), [None] * len(refs)
    for i in sorted(range(len(refs)), key=lambda i: (refs[i][2] - refs[i][0]) * (refs[i][3] - refs[i][1])):
        hit = next((k for k in free if _centre_inside(found[k].box_px, refs[i])), None)
        if hit is not None:
            free.remove(hit)
            out[i] = found[hit]
    return out


@cache
def _photo(name: str) -> tuple:
    return tuple(_run(cv2.imread(str(PHOTOS / name))))


def _run(image, frames: int = 1) -> list:
    backend = MediaPipeBackend()
    try:
        people = [backend(image) for _ in range(frames)]
    finally:
        backend.close()
    return people[-1]


def _centre_inside(box, ref) -> bool:
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    return ref[0] <= cx <= ref[2] and ref[1] <= cy <= ref[3]


def _no_unseen_joint_scored(person, backend_threshold: float = 0.5) -> dict:
    low = np.asarray(person.confidence) < backend_threshold
    assert np.isnan(person.joints_m[low]).all(), "a joint below the visibility threshold was kept"
    rec = score_joints(person.joints_m).record(0)
    unseen = {JOINTS[i] for i in np.flatnonzero(~np.isfinite(person.joints_m).all(axis=1))}
    knees = {"l_knee": "l_knee_flexion_deg", "r_knee": "r_knee_flexion_deg"}
    for joint, angle in knees.items():
        if joint in unseen:
            assert rec["angles"]["measured"][angle] is None and angle in rec["angles"]["not_observed"]
            assert angle in rec["reba"]["assumed"]
    return rec


@pytest.mark.parametrize("name", sorted(PEOPLE))
def test_every_person_in_a_real_photo_is_found(name):
    found = _photo(name)
    for ref, p in zip(PEOPLE[name], _match(found, PEOPLE[name]), strict=True):
        assert p is not None, f"{name}: nobody found in {ref}"
    for p in found:
        _no_unseen_joint_scored(p)


@pytest.mark.parametrize("name", sorted(PEOPLE))
def test_no_false_person_in_a_real_photo(name):
    """Every person found is one of the listed people, or a real person not required; hands (COCO 294, 459), a
    glove and the background are not people."""
    found = _photo(name)
    listed = {id(p) for p in _match(found, PEOPLE[name]) if p is not None}
    extra = [p.box_px for p in found if id(p) not in listed
             and not any(_centre_inside(p.box_px, r) for r in ALSO_REAL.get(name, []))]
    assert not extra, f"{name}: false people at {[[round(v) for v in b] for b in extra]}"


@pytest.mark.parametrize("name", ["COCO_val2014_000000000357.jpg", "bus.jpg"])
def test_a_still_photo_keeps_its_people(name):
    """Seen as a video (10 repeated frames), the people found on the first frame are found on the last: small people
    (COCO 357, 25-50 px), whose crops the track's own model misses, and the man cut at the bus's right border, whose
    crop squeezes his body, are followed in their last landmarks' region."""
    image = cv2.imread(str(PHOTOS / name))
    backend = MediaPipeBackend()
    try:
        frames = [backend(image) for _ in range(10)]
    finally:
        backend.close()
    first, last = (_match(frames[k], PEOPLE[name]) for k in (0, -1))
    assert all(p is not None for p in first)
    missed = [ref for ref, p in zip(PEOPLE[name], last, strict=True) if p is None]
    assert not missed, f"{name}: lost by the 10th frame: {missed}"


def test_portrait_legs_are_not_scored():
    (p,) = _photo("grace_hopper.jpg")
    rec = _no_unseen_joint_scored(p)
    for j in ("l_knee", "r_knee", "l_ankle", "r_ankle", "l_hip", "r_hip"):
        assert np.isnan(p.joints_m[JOINTS.index(j)]).all()
    nobs = set(rec["angles"]["not_observed"])
    assert {"l_knee_flexion_deg", "r_knee_flexion_deg", "legs_bilateral", "trunk_flexion_deg"} <= nobs
    # nothing below the shoulders was seen: the range spans the tables and the score is its worst case
    assert rec["reba"]["score_best"] < rec["reba"]["score"] == rec["reba"]["score_worst"]


def test_bent_worker_is_measured_bent():
    found = _photo("COCO_val2014_000000000474.jpg")
    (p,) = [q for q in found if _centre_inside(q.box_px, PEOPLE["COCO_val2014_000000000474.jpg"][0])]
    rec = score_joints(p.joints_m).record(0)
    assert rec["angles"]["measured"]["trunk_flexion_deg"] > 20.0
    # the far knee is at BlazePose's visibility threshold (0.4-0.5 with the crop): every knee seen is bent
    knees = [rec["angles"]["measured"][k] for k in ("l_knee_flexion_deg", "r_knee_flexion_deg")]
    assert any(k is not None for k in knees) and all(k > 45 for k in knees if k is not None)


@pytest.mark.parametrize("border", ["left", "right", "top", "bottom"])
def test_a_person_cut_at_each_border_is_found(border):
    image = cv2.imread(str(PHOTOS / "COCO_val2014_000000000474.jpg"))
    x0, y0, x1, y1 = PEOPLE["COCO_val2014_000000000474.jpg"][0]
    cut_x, cut_y = round(0.3 * (x1 - x0)), round(0.3 * (y1 - y0))
    crop = {"left": image[:, x0 + cut_x:], "right": image[:, :x1 - cut_x],
            "top": image[y0 + cut_y:], "bottom": image[:y1 - cut_y]}[border]
    found = _run(np.ascontiguousarray(crop))
    assert len(found) == 1, f"{border}: {len(found)} people"
    _no_unseen_joint_scored(found[0])


def test_box_regions_lie_about_the_box_and_about_the_border():
    from sitepose.ergonomics.backends.mediapipe import _box_regions

    (inside,) = _box_regions((100, 50, 140, 150), 640, cut=False)
    # mid-hip at the centre, the size point half the longer side above it (region: 2.5 x 50 = 1.25 x 100 px)
    assert np.allclose(inside, [(120, 100), (120, 50), (120, 75)])
    centre, border = _box_regions((580, 50, 660, 150), 640, cut=True)
    assert np.allclose(centre[:, 0], 620) and np.allclose(border[:, 0], 640)
    assert np.allclose(_box_regions((-30, 50, 20, 150), 640, cut=True)[1][:, 0], 0)


def test_padded_crop_and_clip_box_geometry():
    img = np.arange(5 * 4 * 3, dtype=np.uint8).reshape(5, 4, 3)
    c = padded_crop(img, -2, 3, 4)
    assert c.shape == (4, 4, 3)
    assert (c[:, :2] == 0).all() and (c[2:] == 0).all()
    assert (c[:2, 2:] == img[3:5, 0:2]).all()
    assert clip_box((-10, 2, 50, 99), 4, 5) == (0.0, 2.0, 3.0, 4.0)
