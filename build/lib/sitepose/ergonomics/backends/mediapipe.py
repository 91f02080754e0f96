"""Default offline backend: MediaPipe 0.10.21's bundled BlazePose (legacy ``solutions.pose``, complexity 1), run per
person box from OpenCV's HOG people detector, with per-person tracking ids.

Only ``model_complexity=1`` ships inside the wheel (0 and 2 try to download), so it is fixed here. World landmarks
(metres, origin between the hips, camera axes) are mapped to the 18 joints with
:func:`sitepose.core.skeleton.from_mediapipe33` (hands = index/pinky midpoint) and turned into a z-up frame with
:func:`~sitepose.ergonomics.backends.base.camera_to_world_level`.

Tracking: each track keeps its own MediaPipe instance (so BlazePose's own frame-to-frame tracking works on its
crop) and a box updated from its landmarks; HOG runs every ``detect_every`` frames on a down-scaled image and starts
tracks for boxes that overlap no track; then BlazePose's own detector looks at the whole frame with every tracked
person painted over, to find people HOG missed (bent or kneeling workers), until it finds no one new.

References
----------
Bazarevsky V. et al. (2020), BlazePose: on-device real-time body pose tracking, arXiv:2006.10204. Dalal N.,
Triggs B. (2005), Histograms of oriented gradients for human detection, CVPR.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sitepose.core.skeleton import from_mediapipe33
from sitepose.ergonomics.backends.base import PersonPose3D, camera_to_world_level
from sitepose.ergonomics.backends.detect import HogPeopleDetector
from sitepose.ergonomics.backends.detect import overlap as _overlap
from sitepose.errors import ModelWeightsError

__all__ = ["BlazePosePeopleDetector", "MediaPipeBackend", "clip_box", "mask_others", "padded_crop"]


def clip_box(box, width: int, height: int) -> tuple:
    """(x0, y0, x1, y1) clipped to an image of ``width`` x ``height`` px."""
    x0, y0, x1, y1 = (float(v) for v in box)
    return (min(max(x0, 0.0), width - 1.0), min(max(y0, 0.0), height - 1.0),
            min(max(x1, 0.0), width - 1.0), min(max(y1, 0.0), height - 1.0))


def mask_others(image: np.ndarray, own, others, fill) -> np.ndarray:
    """``image`` with the boxes of other tracked people painted ``fill``, except where they overlap ``own``: a
    track's model then cannot jump to a more salient neighbour inside its crop."""
    if not others:
        return image
    h, w = image.shape[:2]
    out = image.copy()
    for b in others:
        x0, y0, x1, y1 = (round(v) for v in clip_box(b, w, h))
        out[y0:y1 + 1, x0:x1 + 1] = fill
    ox0, oy0, ox1, oy1 = (round(v) for v in clip_box(own, w, h))
    out[oy0:oy1 + 1, ox0:ox1 + 1] = image[oy0:oy1 + 1, ox0:ox1 + 1]
    return out


def padded_crop(image: np.ndarray, x0: int, y0: int, size: int) -> np.ndarray:
    """The ``size`` x ``size`` square at (x0, y0) of ``image``, zero-padded where it extends past the image."""
    h, w = image.shape[:2]
    out = np.zeros((size, size) + image.shape[2:], dtype=image.dtype)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + size, w), min(y0 + size, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out


def _no_collapse(new, old, keep: float = 0.9):
    """The new box, grown about its centre to at least ``keep`` of the old box's size (a crop never collapses)."""
    cx, cy = (new[0] + new[2]) / 2, (new[1] + new[3]) / 2
    hw = max(new[2] - new[0], keep * (old[2] - old[0])) / 2
    hh = max(new[3] - new[1], keep * (old[3] - old[1])) / 2
    return (cx - hw, cy - hh, cx + hw, cy + hh)


@dataclass
class _Track:
    tid: int
    box: tuple
    model: object
    misses: int = 0


@dataclass
class MediaPipeBackend:
    """Several people per frame: HOG boxes + a MediaPipe Pose per tracked person.

    Parameters
    ----------
    max_people : most tracks at once.
    detect_every : run the HOG detector every this many frames (it costs more than the pose model).
    discover, discover_every : look for people HOG missed (BlazePose's detector on windows, tracked people masked)
        every this many frames, and on every detection frame while nobody is tracked.
    min_visibility : landmarks below this visibility (BlazePose's own score, 0..1), or outside the image, are not
        seen: their joints are NaN and no angle is measured from them (``not_observed`` names them).
    min_seen_joints, min_seen_px : a result with fewer seen joints, or whose seen joints span less, is no person.
    small_windows_min_px : discovery also tries half-size windows on images at least this large (short side).
    crop_margins : half-sides of the square crop about a track's box, as fractions of the box's longer side, tried
        in turn until BlazePose finds the person.
    pitch_down_deg : camera pitch below the horizon (deg), for the vertical of the world frame.
    """

    max_people: int = 4
    detect_every: int = 15
    min_visibility: float = 0.5
    pitch_down_deg: float = 0.0
    max_misses: int = 5
    detect_widths_px: tuple = (400, 560)
    discover: bool = True
    discover_every: int = 45
    crop_margins: tuple = (0.65, 0.8, 1.0, 0.5)
    min_seen_joints: int = 5
    small_windows_min_px: int = 600
    min_seen_px: float = 40.0
    _finder: object = field(default=None, repr=False)
    _tracks: list = field(default_factory=list, repr=False)
    _next_id: int = 0
    _frame: int = 0

    def __post_init__(self) -> None:
        try:
            import mediapipe as mp
        except ImportError as exc:  # pragma: no cover - the dependency is pinned
            raise ModelWeightsError(f"mediapipe: cannot import ({exc}); install mediapipe==0.10.21") from None
        self._mp = mp
        self._detector = HogPeopleDetector(self.detect_widths_px)

    def _new_model(self):
        return self._mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1, smooth_landmarks=True,
                                            min_detection_confidence=0.5, min_tracking_confidence=0.5)

    def _detect(self, image) -> list[tuple]:
        return self._detector(image)

    def find_people(self, image, known: list | tuple = (), limit: int | None = None) -> list[tuple]:
        """Boxes of people not among ``known`` boxes: BlazePose's own detector (it ships in the mediapipe wheel) on
        the whole frame and on overlapping square windows at two scales, with every known person painted over,
        until no window shows anyone new. Finds bent, crouched and kneeling people that HOG (trained on upright
        pedestrians) misses; ``limit`` caps how many new people."""
        h, w = image.shape[:2]
        windows = [(0.0, 0.0, float(w), float(h))]
        # half-size windows only where a person could be too small for BlazePose in a full-height window (they cost
        # a pass of about 15 more model runs on every discovery frame)
        sides = (float(min(h, w)), min(h, w) / 2.0) if min(h, w) >= self.small_windows_min_px else (float(min(h, w)),)
        for side in sides:
            # overlapping squares at half-side steps, the last one flush with the far edge (every pixel covered)
            ys = np.linspace(0.0, h - side, int(np.ceil((h - side) / (side / 2))) + 1)
            xs = np.linspace(0.0, w - side, int(np.ceil((w - side) / (side / 2))) + 1)
            windows += [(x, y, x + side, y + side) for y in ys for x in xs]
        if self._finder is None:
            self._finder = self._mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1)
        fill = np.median(image[::4, ::4].reshape(-1, image.shape[-1]), axis=0).astype(image.dtype)
        boxes, new = list(known), []
        limit = self.max_people if limit is None else limit
        found = True
        while found and len(new) < limit:
            found = False
            masked = image.copy()
            for x0, y0, x1, y1 in boxes:
                mx, my = 0.25 * (x1 - x0), 0.1 * (y1 - y0)
                masked[int(max(0, y0 - my)):int(min(h, y1 + my)), int(max(0, x0 - mx)):int(min(w, x1 + mx))] = fill
            for win in windows:
                res = self._run(self._finder, masked, win, margin=0.5)
                if res is None:
                    continue
                cand, box = self._person(-1, *res, shape=image.shape)
                if self._plausible(cand) and all(_overlap(box, b) < 0.5 for b in boxes):
                    boxes.append(box)
                    new.append(box)
                    found = True
                    break
        return new

    def _discover(self, image) -> None:
        """Start tracks for the people HOG missed (:meth:`find_people`)."""
        for box in self.find_people(image, [t.box for t in self._tracks], self.max_people - len(self._tracks)):
            self._tracks.append(_Track(self._next_id, box, self._new_model()))
            self._next_id += 1

    def _run(self, model, image, box, margin: float = 0.65):
        """BlazePose on a square crop about ``box``: the box is clipped to the image first (BlazePose predicts the
        hidden parts of a person cut by the frame, and a crop centred on predicted legs below the image would cut
        off the head), and the square is padded where it extends past the image, so the person keeps the scale and
        centre the model expects."""
        h, w = image.shape[:2]
        x0, y0, x1, y1 = clip_box(box, w, h)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, margin * max(x1 - x0, y1 - y0)
        size = max(round(2 * half), 16)
        bx0, by0 = round(cx - half), round(cy - half)
        crop = padded_crop(image, bx0, by0, size)
        res = model.process(np.ascontiguousarray(crop[:, :, ::-1]))
        if res.pose_world_landmarks is None or res.pose_landmarks is None:
            return None
        world = np.array([[p.x, p.y, p.z] for p in res.pose_world_landmarks.landmark])
        vis = np.array([p.visibility for p in res.pose_landmarks.landmark])
        img = np.array([[p.x * size + bx0, p.y * size + by0] for p in res.pose_landmarks.landmark])
        return world, img, vis

    def _person(self, tid, world, img, vis, shape=None) -> tuple[PersonPose3D, tuple]:
        """The 18 joints of one BlazePose result; a joint whose visibility is below ``min_visibility``, or whose
        landmark lies outside the image, is not seen: NaN in ``joints_m`` and ``keypoints_px`` (its confidence
        kept), so no angle is measured from it."""
        seen = vis >= self.min_visibility
        if shape is not None:
            h, w = shape[:2]
            seen &= (img[:, 0] >= 0) & (img[:, 0] <= w - 1) & (img[:, 1] >= 0) & (img[:, 1] <= h - 1)
        j, _ = from_mediapipe33(camera_to_world_level(world, self.pitch_down_deg))
        kp, _ = from_mediapipe33(img)
        kp_all = kp.copy()
        conf, _ = from_mediapipe33(np.repeat(vis[:, None], 2, axis=1))
        # a joint built from several landmarks (thorax, pelvis, head, hands) is seen when all of them are
        seen18, _ = from_mediapipe33(np.repeat(seen[:, None].astype(float), 2, axis=1))
        unseen = ~(seen18[:, 0] == 1.0)
        j[unseen], kp[unseen] = np.nan, np.nan
        # the box of every landmark (BlazePose predicts hidden ones too), so that a crop never shrinks onto a part
        box = (float(img[:, 0].min()), float(img[:, 1].min()), float(img[:, 0].max()), float(img[:, 1].max()))
        if shape is not None:
            box = clip_box(box, shape[1], shape[0])
        return PersonPose3D(j, kp, conf[:, 0], box, tid, kp_all), box

    def _plausible(self, person: PersonPose3D) -> bool:
        """A result is a person when at least ``min_seen_joints`` joints are seen and the seen joints span at least
        ``min_seen_px`` (BlazePose answers with a few low-visibility landmarks on clutter)."""
        kp = person.keypoints_px[np.isfinite(person.keypoints_px).all(axis=1)]
        return len(kp) >= self.min_seen_joints and float(np.ptp(kp, axis=0).max()) >= self.min_seen_px

    def __call__(self, image: np.ndarray) -> list[PersonPose3D]:
        """Poses of the people in one BGR frame (tracks carry over between calls)."""
        k = self._frame
        detect = k % self.detect_every == 0 or not self._tracks
        self._frame += 1
        if detect:
            for box in self._detect(image):
                match = max(self._tracks, key=lambda t: _overlap(box, t.box), default=None)
                if match is not None and _overlap(box, match.box) >= 0.5:
                    # a fresh detection re-seeds the matched track's box (the union keeps the whole person)
                    match.box = (min(box[0], match.box[0]), min(box[1], match.box[1]),
                                 max(box[2], match.box[2]), max(box[3], match.box[3]))
                elif len(self._tracks) < self.max_people:
                    self._tracks.append(_Track(self._next_id, box, self._new_model()))
                    self._next_id += 1
        if self.discover and len(self._tracks) < self.max_people and (
                (detect and not self._tracks) or k % self.discover_every == 0):
            self._discover(image)
        if not self._tracks:
            return []
        out = []
        boxes = {t.tid: t.box for t in self._tracks}
        fill = image[::8, ::8].reshape(-1, image.shape[-1]).mean(axis=0).astype(image.dtype)
        for t in list(self._tracks):
            view = mask_others(image, t.box, [b for i, b in boxes.items() if i != t.tid], fill)
            res = None
            for margin in self.crop_margins:  # BlazePose's detector is sensitive to the crop's scale: retry
                res = self._run(t.model, view, t.box, margin)
                if res is not None:
                    break
            person, box = self._person(t.tid, *res, shape=image.shape) if res is not None else (None, None)
            if person is None or not self._plausible(person):
                t.misses += 1
                if t.misses > self.max_misses:
                    t.model.close()
                    self._tracks.remove(t)
                continue
            t.misses = 0
            t.box = _no_collapse(box, t.box)
            out.append(person)
        # two tracks on one person: keep the older
        for a in list(self._tracks):
            for b in list(self._tracks):
                if a.tid < b.tid and a in self._tracks and b in self._tracks and _overlap(a.box, b.box) > 0.7:
                    b.model.close()
                    self._tracks.remove(b)
                    out = [p for p in out if p.track_id != b.tid]
        return out

    def close(self) -> None:
        for t in self._tracks:
            t.model.close()
        self._tracks.clear()
        if self._finder is not None:
            self._finder.close()
            self._finder = None


class BlazePosePeopleDetector:
    """Person boxes (x0, y0, x1, y1) px from BlazePose's detector alone (:meth:`MediaPipeBackend.find_people`), a
    drop-in for :class:`~sitepose.ergonomics.backends.detect.HogPeopleDetector`; its model ships in the mediapipe
    wheel, nothing is downloaded."""

    def __init__(self, max_people: int = 6) -> None:
        self._backend = MediaPipeBackend(max_people=max_people, detect_widths_px=(), discover=False)

    def __call__(self, image) -> list[tuple]:
        return self._backend.find_people(image)

    def close(self) -> None:
        self._backend.close()
