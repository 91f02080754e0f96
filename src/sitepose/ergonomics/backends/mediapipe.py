"""Default offline backend: MediaPipe 0.10.21's bundled BlazePose (legacy ``solutions.pose``, complexity 1), run per
person box from OpenCV's HOG people detector, with per-person tracking ids.

Only ``model_complexity=1`` ships inside the wheel (0 and 2 try to download), so it is fixed here. World landmarks
(metres, origin between the hips, camera axes) are mapped to the 18 joints with
:func:`sitepose.core.skeleton.from_mediapipe33` (hands = index/pinky midpoint) and turned into a z-up frame with
:func:`~sitepose.ergonomics.backends.base.camera_to_world_level`.

Tracking: each track keeps its own MediaPipe instance (so BlazePose's own frame-to-frame tracking works on its
crop) and a box updated from its landmarks; HOG runs every ``detect_every`` frames on a down-scaled image and starts
tracks for boxes that overlap no track; then BlazePose's own detector looks at the whole frame and at overlapping
windows and keeps every detection (not only the best, as ``solutions.pose`` does), and BlazePose's landmark model
checks each one on the detector's own rotated region: people HOG missed (bent, kneeling, seated, side by side),
small people (half-size windows), people cut by the left or right border (windows centred on it) and close-ups cut
at the bottom (the frame on a larger canvas).

References
----------
Bazarevsky V. et al. (2020), BlazePose: on-device real-time body pose tracking, arXiv:2006.10204. Dalal N.,
Triggs B. (2005), Histograms of oriented gradients for human detection, CVPR.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitepose.core.skeleton import from_mediapipe33
from sitepose.ergonomics.backends.base import PersonPose3D, to_level_world
from sitepose.ergonomics.backends.detect import HogPeopleDetector
from sitepose.ergonomics.backends.detect import overlap as _overlap
from sitepose.errors import ModelWeightsError

__all__ = [
    "BENT_PASSES",
    "BlazePosePeopleDetector",
    "BlazePosePerson",
    "MediaPipeBackend",
    "clip_box",
    "crop_pass",
    "mask_others",
    "mask_to_skeleton_px",
    "padded_crop",
    "pass_to_crop",
    "trunk_from_vertical_deg",
]


@dataclass(frozen=True)
class BlazePosePerson(PersonPose3D):
    """A :class:`PersonPose3D` that also keeps BlazePose's 33 landmarks as the model gave them, seen or not: image
    (33, 2) px, world (33, 3) m in camera axes about the hips, visibility (33,) 0..1 (inputs of a 2D-to-3D lifter)."""

    landmarks_px: np.ndarray | None = None
    landmarks_world_m: np.ndarray | None = None
    landmarks_visibility: np.ndarray | None = None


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


BENT_PASSES = ("mirror", "cw", "ccw")
"""The extra passes of a deeply bent person's crop: mirrored left-right, turned 90 deg clockwise, counter-clockwise."""
# Raised whenever the backend's answers on the same frames change (2: the bent passes on by default; 3: a bent
# person's wider crop, ``bent_margin``; 4: CenterNet's boxes cut by a side border, ``follow``; 5: HOG and discovery
# on their schedule while nobody is tracked); the lifter's render cache
# (`sitepose.studies.lifter_training.render_clip`) keys on it, so its 2D is never an older backend's.
ANSWERS_REVISION = 5
_SWAP33 = np.array([0, 4, 5, 6, 1, 2, 3, 8, 7, 10, 9] + [i + (1 if i % 2 else -1) for i in range(11, 33)])


def crop_pass(crop: np.ndarray, kind: str) -> np.ndarray:
    """A square crop as one of the passes sees it: "plain", "mirror" (left-right), "cw" or "ccw" (turned 90 deg)."""
    if kind == "mirror":
        return crop[:, ::-1]
    if kind == "cw":
        return np.rot90(crop, -1)
    if kind == "ccw":
        return np.rot90(crop, 1)
    if kind != "plain":
        raise ValueError(f"pass: {kind!r} is not plain, mirror, cw or ccw")
    return crop


def pass_to_crop(kind: str, norm_xy, world_m, visibility) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BlazePose's 33 landmarks of a pass (:func:`crop_pass`) in the plain crop's terms: image (33, 2) normalised to
    the crop, world (33, 3) m in its camera axes, visibility (33,); a mirrored pass's left and right swap back."""
    xy, w, v = np.asarray(norm_xy, float), np.asarray(world_m, float), np.asarray(visibility, float)
    if kind == "mirror":
        xy, w = np.stack([1.0 - xy[:, 0], xy[:, 1]], -1), w * [-1.0, 1.0, 1.0]
        return xy[_SWAP33], w[_SWAP33], v[_SWAP33]
    if kind == "cw":
        return np.stack([xy[:, 1], 1.0 - xy[:, 0]], -1), np.stack([w[:, 1], -w[:, 0], w[:, 2]], -1), v
    if kind == "ccw":
        return np.stack([1.0 - xy[:, 1], xy[:, 0]], -1), np.stack([-w[:, 1], w[:, 0], w[:, 2]], -1), v
    return xy, w, v


def _torso_px(landmarks_px) -> np.ndarray:
    """Mid-hip to mid-shoulder (px) of BlazePose's 33 landmarks."""
    lm = np.asarray(landmarks_px, float)
    return (lm[11] + lm[12]) / 2 - (lm[23] + lm[24]) / 2


def trunk_from_vertical_deg(landmarks_px) -> float:
    """The 2D trunk's angle (deg) from the image's up: mid-hip to mid-shoulder of BlazePose's 33 landmarks."""
    vx, vy = _torso_px(landmarks_px)
    return float(np.degrees(np.arctan2(abs(vx), -vy)))


def mask_to_skeleton_px(keypoints_px, mask, res_px: int = 128) -> float:
    """How much of a person's segmentation ``mask`` (a square crop, 0..1) a 2D skeleton leaves unexplained: the mean
    distance (crop px) from the mask's pixels (> 0.5) to the nearest bone between the 18 ``keypoints_px`` (crop px;
    :data:`sitepose.core.skeleton.BONES`), at ``res_px`` resolution; inf for an empty mask. Legs folded onto the
    torso leave the legs' part of the mask far from every bone."""
    import cv2

    from sitepose.core.skeleton import BONES

    size = mask.shape[0]
    m = cv2.resize(np.asarray(mask, np.float32), (res_px, res_px), interpolation=cv2.INTER_AREA) > 0.5
    if not m.any():
        return math.inf
    canvas = np.full((res_px, res_px), 255, np.uint8)
    p = np.asarray(keypoints_px, float) * (res_px / size)
    for a, b in BONES:
        cv2.line(canvas, (round(p[a, 0]), round(p[a, 1])), (round(p[b, 0]), round(p[b, 1])), 0, 1)
    dist = cv2.distanceTransform(canvas, cv2.DIST_L2, 3)
    return float(dist[m].mean()) * size / res_px


# BlazePose's detector as in mediapipe/modules/pose_detection/pose_detection_cpu.pbtxt (Apache-2.0), with its score
# threshold exposed; the landmark model is the wheel's registered PoseLandmarkByRoiCpu subgraph.
_DETECT_GRAPH = """
input_stream: "image"
output_stream: "detections"
node { calculator: "ImageToTensorCalculator" input_stream: "IMAGE:image" output_stream: "TENSORS:tensors"
  output_stream: "LETTERBOX_PADDING:padding"
  options { [mediapipe.ImageToTensorCalculatorOptions.ext] { output_tensor_width: 224 output_tensor_height: 224
    keep_aspect_ratio: true output_tensor_float_range { min: -1.0 max: 1.0 } border_mode: BORDER_ZERO } } }
node { calculator: "InferenceCalculator" input_stream: "TENSORS:tensors" output_stream: "TENSORS:raw"
  options { [mediapipe.InferenceCalculatorOptions.ext] {
    model_path: "mediapipe/modules/pose_detection/pose_detection.tflite" delegate { xnnpack {} } } } }
node { calculator: "SsdAnchorsCalculator" output_side_packet: "anchors"
  options { [mediapipe.SsdAnchorsCalculatorOptions.ext] { num_layers: 5 min_scale: 0.1484375 max_scale: 0.75
    input_size_height: 224 input_size_width: 224 anchor_offset_x: 0.5 anchor_offset_y: 0.5
    strides: 8 strides: 16 strides: 32 strides: 32 strides: 32 aspect_ratios: 1.0 fixed_anchor_size: true } } }
node { calculator: "TensorsToDetectionsCalculator" input_stream: "TENSORS:raw" input_side_packet: "ANCHORS:anchors"
  output_stream: "DETECTIONS:all"
  options { [mediapipe.TensorsToDetectionsCalculatorOptions.ext] { num_classes: 1 num_boxes: 2254 num_coords: 12
    box_coord_offset: 0 keypoint_coord_offset: 4 num_keypoints: 4 num_values_per_keypoint: 2 sigmoid_score: true
    score_clipping_thresh: 100.0 reverse_output_order: true x_scale: 224.0 y_scale: 224.0 h_scale: 224.0
    w_scale: 224.0 min_score_thresh: %r } } }
node { calculator: "NonMaxSuppressionCalculator" input_stream: "all" output_stream: "kept"
  options { [mediapipe.NonMaxSuppressionCalculatorOptions.ext] { min_suppression_threshold: 0.3
    overlap_type: INTERSECTION_OVER_UNION algorithm: WEIGHTED } } }
node { calculator: "DetectionLetterboxRemovalCalculator" input_stream: "DETECTIONS:kept"
  input_stream: "LETTERBOX_PADDING:padding" output_stream: "DETECTIONS:detections" }
"""
_LANDMARK_GRAPH = """
input_stream: "image"
input_stream: "roi"
output_stream: "landmarks"
output_stream: "world_landmarks"
node { calculator: "PoseLandmarkByRoiCpu" input_side_packet: "MODEL_COMPLEXITY:model_complexity"
  input_stream: "IMAGE:image" input_stream: "ROI:roi"
  output_stream: "LANDMARKS:landmarks" output_stream: "WORLD_LANDMARKS:world_landmarks" }
"""


class _BlazePoseGraphs:
    """BlazePose's two models from the mediapipe wheel as two small graphs: every person the detector sees in a
    window (``solutions.pose`` keeps only the best), and the 33 landmarks in a given rotated region."""

    def __init__(self, min_score: float) -> None:
        from google.protobuf import text_format
        from mediapipe.calculators.tensor import (  # noqa: F401 - register the options' proto extensions
            image_to_tensor_calculator_pb2,
            inference_calculator_pb2,
            tensors_to_detections_calculator_pb2,
        )
        from mediapipe.calculators.tflite import ssd_anchors_calculator_pb2  # noqa: F401
        from mediapipe.calculators.util import non_max_suppression_calculator_pb2  # noqa: F401
        from mediapipe.framework import calculator_pb2
        from mediapipe.framework.formats import rect_pb2
        from mediapipe.python.solution_base import PacketDataType, SolutionBase

        def graph(text):
            return text_format.Parse(text, calculator_pb2.CalculatorGraphConfig())

        self._rect = rect_pb2.NormalizedRect
        self._detector = SolutionBase(graph_config=graph(_DETECT_GRAPH % float(min_score)), outputs=["detections"])
        self._landmarks = SolutionBase(graph_config=graph(_LANDMARK_GRAPH), side_inputs={"model_complexity": 1},
                                       outputs=["landmarks", "world_landmarks"],
                                       stream_type_hints={"roi": PacketDataType.PROTO})

    def detect(self, rgb: np.ndarray, window) -> list[tuple[float, np.ndarray]]:
        """(score, keypoints px (4, 2): mid-hip, full-body size point, mid-shoulder, upper-body size point) of
        every person the detector finds in ``window`` (x0, y0, x1, y1) of ``rgb``, in image px."""
        x0, y0, x1, y1 = (round(v) for v in window)
        crop = np.ascontiguousarray(rgb[y0:y1, x0:x1])
        h, w = crop.shape[:2]
        if min(h, w) < 2:
            return []  # MediaPipe refuses an empty region (a window of a 1 px frame)
        res = self._detector.process({"image": crop})
        return [(float(d.score[0]),
                 np.array([(k.x * w + x0, k.y * h + y0) for k in d.location_data.relative_keypoints]))
                for d in res.detections or []]

    def landmarks(self, rgb: np.ndarray, keypoints_px: np.ndarray):
        """(world (33, 3) m, image (33, 2) px, visibility (33,)) in the detection's region (a square of 2.5 times
        the hip-to-size-point distance about the mid-hip, turned upright as MediaPipe's own pipeline does), or
        None when the landmark model says no person is there."""
        h, w = rgb.shape[:2]
        (hx, hy), (sx, sy) = keypoints_px[0], keypoints_px[1]
        side = 2.5 * math.hypot(sx - hx, sy - hy)
        if side < 1.0:
            return None
        rot = math.pi / 2 - math.atan2(hy - sy, sx - hx)
        rot -= 2 * math.pi * math.floor((rot + math.pi) / (2 * math.pi))
        roi = self._rect(x_center=hx / w, y_center=hy / h, width=side / w, height=side / h, rotation=rot)
        res = self._landmarks.process({"image": rgb, "roi": roi})
        if res.landmarks is None or res.world_landmarks is None:
            return None
        world = np.array([[p.x, p.y, p.z] for p in res.world_landmarks.landmark])
        img = np.array([[p.x * w, p.y * h] for p in res.landmarks.landmark])
        vis = np.array([p.visibility for p in res.landmarks.landmark])
        return world, img, vis

    def close(self) -> None:
        self._detector.close()
        self._landmarks.close()


def _within(keypoints_px: np.ndarray, box, share: float, margin: float = 0.1) -> bool:
    """At least ``share`` of the seen keypoints lie in ``box`` grown by ``margin`` of its size on every side."""
    kp = keypoints_px[np.isfinite(keypoints_px).all(axis=1)]
    mx, my = margin * (box[2] - box[0]), margin * (box[3] - box[1])
    ok = (kp[:, 0] >= box[0] - mx) & (kp[:, 0] <= box[2] + mx) & (kp[:, 1] >= box[1] - my) & (kp[:, 1] <= box[3] + my)
    return len(kp) > 0 and float(ok.mean()) >= share


def _resized_region(kp: np.ndarray, factor: float) -> np.ndarray:
    """The keypoints with the size point moved so that the landmark region is ``factor`` times the box's longer side
    (1.25 as laid out)."""
    out = kp.copy()
    out[1] = kp[0] + (kp[1] - kp[0]) * factor / 1.25
    return out


def _upright_body(landmarks_px: np.ndarray, max_torso: float) -> bool:
    """BlazePose's 33 landmarks (seen or not) look like a standing, bent, seated or crouched body: the torso (mid-
    shoulder to mid-hip) at most ``max_torso`` of the landmarks' height. Upright people measure 0.3-0.5, crouched
    and seated ones up to 0.55; the detector's answers on a hand or a glove put the whole "body" within the torso's
    length (0.9-1.5)."""
    torso = float(np.hypot(*_torso_px(landmarks_px)))
    return torso <= max_torso * float(np.ptp(landmarks_px[:, 1]))


def _cut(landmarks_px: np.ndarray, width: int) -> bool:
    """Landmarks (seen or not) reach past the left or right border of an image ``width`` px wide."""
    return bool(landmarks_px[:, 0].min() < 0 or landmarks_px[:, 0].max() > width - 1)


def _box_regions(box, width: int, cut: bool) -> list[np.ndarray]:
    """Detector-style keypoints (mid-hip, size point, mid-shoulder; px) laying the landmark model's region over a
    person's box (x0, y0, x1, y1): a square of 1.25 times its longer side about its centre and, where the person is
    ``cut`` by the left or right border of an image ``width`` px wide, the same about the border, where a cut
    person's hips often lie (the landmark model answered there, not about the visible part's centre)."""
    x0, y0, x1, y1 = box
    side, cy = max(x1 - x0, y1 - y0), (y0 + y1) / 2
    xs = [(x0 + x1) / 2, *((0.0 if x0 < 0 else float(width),) if cut else ())]
    return [np.array([(cx, cy), (cx, cy - side / 2), (cx, y0 + 0.25 * (y1 - y0))]) for cx in xs]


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
    seed: tuple | None = None  # discovery's landmarks of this frame, used if the track's own model misses or fails
    passes: dict = field(default_factory=dict)  # the bent passes' own models (BlazePose tracks in each)
    lead: str = "plain"  # the pass that won the last comparison of the bent passes
    since: int | None = None  # bent frames since that comparison (None: the person is upright)
    min_px: float | None = None  # the seen joints' least span of a plausible answer (None: ``min_seen_px``)
    last: np.ndarray | None = None  # BlazePose's 33 landmarks (px) of the last answer, seen or not

    def close(self) -> None:
        self.model.close()
        for m in self.passes.values():
            m.close()
        self.passes.clear()


@dataclass
class MediaPipeBackend:
    """Several people per frame: HOG boxes + a MediaPipe Pose per tracked person.

    Parameters
    ----------
    max_people : most tracks at once.
    detect_every : run the HOG detector every this many frames (it costs more than the pose model).
    discover, discover_every : look for people HOG missed (BlazePose's detector on windows, every detection checked
        by the landmark model) every this many frames, and every ``detect_every`` frames while nobody is tracked.
    discover_min_score : the detector's score (0..1) from which a detection is checked (MediaPipe's own is 0.5).
    min_visibility : landmarks below this visibility (BlazePose's own score, 0..1), or outside the image, are not
        seen: their joints are NaN and no angle is measured from them (``not_observed`` names them).
    min_seen_joints, min_seen_px : a result with fewer seen joints, or whose seen joints span less, is no person.
    discover_min_height : a new person's landmarks (seen or not) span at least this fraction of the image height
        (BlazePose's detector also fires on a hand or a head at a small scale).
    small_windows_min_px : discovery also tries half-size windows on images at least this large (short side; 0:
        always), keeping their detections from ``small_windows_min_score`` (the hands and gloves the detector sees in
        small windows score below 0.6; people 45 px tall score 0.85-0.98).
    border_windows : discovery also tries squares of both sizes centred on the left and right borders (black beyond
        the frame), from ``small_windows_min_score``, for people cut by a border; a person found there must reach
        past the border.
    discover_pad : (left, top, right, bottom) margins, as fractions of the image height, of a canvas of the frame's
        replicated edges that the detector also sees whole (a close-up cut at the bottom: room for the body).
    discover_max_torso : a new person's torso is at most this fraction of its landmarks' height (a hand or a glove
        taken for a body spans about its own torso).
    discover_spread : in a video, discoveries after the first frame take turns over the half-size and border
        windows, a 1/``discover_spread`` share each.
    small_people_min_score, small_people_min_px : a discovered person whose detection scores at least
        ``small_people_min_score`` needs its seen joints to span only ``small_people_min_px`` (people 20-40 px tall,
        seen from afar), and so does its track.
    crop_margins : half-sides of the square crop about a track's box, as fractions of the box's longer side, tried
        in turn until BlazePose finds the person.
    follow : where a track's own model finds nobody on its crop, answers off the track's box, or the person is cut by
        a side border, the landmark model alone looks in the region of the track's last landmarks
        (:meth:`_follow`).
    bent_passes : where a track's 2D trunk leans at least ``bent_trunk_deg`` from the image's up, BlazePose also
        sees the crop mirrored and turned 90 deg both ways (:data:`BENT_PASSES`, each pass its own tracking model),
        and the answer whose skeleton best explains the plain pass's segmentation mask is kept
        (:func:`mask_to_skeleton_px`): BlazePose folds a deeply bent worker's legs onto the torso in some views, and
        one of the other passes often has them right; the three extra passes run side by side on threads.
        ``bent_every``: the passes are compared every this many bent frames, the winner alone running in between.
        ``bent_margin``: the crop's half-side (as ``crop_margins``) for a person bent at the last frame, tried first:
        a bent person's landmarks often fold the legs onto the torso, and the crop about them then cuts off the
        feet (the true ankles lay outside 22-41 % of the bent held-out crops at 0.65).
    pitch_down_deg : camera pitch below the horizon (deg), for the vertical of the world frame.
    world_from_camera_rot : the camera's measured rotation (3 x 3, world z up; ``markers ground-pose``), in place of
        ``pitch_down_deg``: pitch and roll.
    """

    max_people: int = 8
    detect_every: int = 15
    min_visibility: float = 0.5
    pitch_down_deg: float = 0.0
    world_from_camera_rot: object = None
    max_misses: int = 5
    detect_widths_px: tuple = (400, 560)
    discover: bool = True
    discover_every: int = 45
    discover_min_score: float = 0.3
    discover_min_height: float = 0.1
    crop_margins: tuple = (0.65, 0.8, 1.0, 0.5)
    min_seen_joints: int = 5
    small_windows_min_px: int = 0
    small_windows_min_score: float = 0.6
    border_windows: bool = True
    discover_pad: tuple = (0.25, 0.1, 0.25, 0.3)
    discover_max_torso: float = 0.75
    discover_spread: int = 4
    small_people_min_score: float = 0.8
    small_people_min_px: float = 20.0
    discover_net: bool = True
    net_min_score: float = 0.3
    net_small_score: float = 0.35
    net_roi_sizes: tuple = (1.25, 2.0, 1.0)
    net_agree: float = 0.8
    min_seen_px: float = 40.0
    follow: bool = True
    bent_passes: bool = True
    bent_trunk_deg: float = 45.0
    bent_every: int = 1
    bent_margin: float | None = 1.1
    _threads: object = field(default=None, repr=False)
    _finder: object = field(default=None, repr=False)
    _net: object = field(default=None, repr=False)
    _tracks: list = field(default_factory=list, repr=False)
    _next_id: int = 0
    _frame: int = 0
    _discoveries: int = 0

    def __post_init__(self) -> None:
        try:
            import mediapipe as mp
        except ImportError as exc:  # pragma: no cover - the dependency is pinned
            raise ModelWeightsError(f"mediapipe: cannot import ({exc}); install mediapipe==0.10.21") from None
        self._mp = mp
        self._detector = HogPeopleDetector(self.detect_widths_px)

    def _new_model(self, segmentation: bool | None = None):
        seg = self.bent_passes if segmentation is None else segmentation
        return self._mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1, smooth_landmarks=True,
                                            enable_segmentation=seg, smooth_segmentation=False,
                                            min_detection_confidence=0.5, min_tracking_confidence=0.5)

    def _detect(self, image) -> list[tuple]:
        return self._detector(image)

    def find_people(self, image, known: list | tuple = (), limit: int | None = None) -> list[tuple]:
        """Boxes of people not among ``known`` boxes (:meth:`_find`)."""
        return [found[0] for found in self._find(image, known, limit)]

    def _windows(self, h: int, w: int) -> tuple[list, list, list]:
        """Square windows (x0, y0, x1, y1) px of discovery: the whole frame and squares of the short side at half-side
        steps; half-size squares (``small_windows_min_px``); and squares of both sizes centred on the left and right
        borders (half outside the frame, ``border_windows``)."""
        side = float(min(h, w))
        sides = (side, side / 2.0) if min(h, w) >= self.small_windows_min_px else (side,)
        grid: list[list] = [[(0.0, 0.0, float(w), float(h))], [], []]
        for k, sd in enumerate(sides):
            # overlapping squares at half-side steps, the last one flush with the far edge (every pixel covered)
            ys = np.linspace(0.0, h - sd, int(np.ceil((h - sd) / (sd / 2))) + 1)
            xs = np.linspace(0.0, w - sd, int(np.ceil((w - sd) / (sd / 2))) + 1)
            grid[k] += [(x, y, x + sd, y + sd) for y in ys for x in xs]
            if self.border_windows:
                grid[2] += [(x - sd / 2, y, x + sd / 2, y + sd) for y in ys for x in (0.0, float(w))]
        return grid[0], grid[1], grid[2]

    def _find(self, image, known=(), limit: int | None = None, part: tuple | None = None) -> list[tuple]:
        """(box, landmarks, min_px) of people not among ``known`` boxes: BlazePose's detector (it ships in the mediapipe
        wheel) on the whole frame and on overlapping square windows at two scales keeps every detection, best score
        first; the landmark model checks each in the detector's region, and a plausible person whose box overlaps
        no known or found box is new. Finds bent, crouched, kneeling and seated people that HOG (trained on upright
        pedestrians) misses, several per window; ``limit`` caps how many new people; ``part`` (i, n): only every
        n-th half-size and border window from the i-th.

        The whole frame's windows are checked first, then the half-size ones (from ``small_windows_min_score``),
        then two padded views for the people still missed: windows centred on the left and right borders over a
        black margin (the detector needs a person well inside its window, and one cut by a border sits at the edge
        of every window flush with it), and the frame on a larger canvas of its replicated edges (``discover_pad``:
        room for the body of a close-up cut at the bottom, whose face alone fills the frame). Landmarks outside the
        frame are not seen (:meth:`_person`); ``min_px`` is the least span of seen joints the person was checked
        with (``small_people_min_px`` for a confident detection)."""
        h, w = image.shape[:2]
        if self._finder is None:
            self._finder = _BlazePoseGraphs(self.discover_min_score)
        rgb = np.ascontiguousarray(image[:, :, ::-1])
        full, small, border = self._windows(h, w)
        if part is not None:
            small, border = small[part[0]::part[1]], border[part[0]::part[1]]
        # views of the frame: (image, offset of the frame's origin in it)
        views = [(rgb, np.zeros(2))]
        # candidates: (kind, score, keypoints px, view, CenterNet's box or None)
        found = [(0, s, kp, 0, None) for win in full for s, kp in self._finder.detect(rgb, win)]
        found += [(1, s, kp, 0, None) for win in small for s, kp in self._finder.detect(rgb, win)
                  if s >= self.small_windows_min_score]
        border_view = -1
        if border:
            m = round(min(h, w) / 2)
            border_view = len(views)
            views.append((np.ascontiguousarray(np.pad(rgb, ((0, 0), (m, m), (0, 0)))), np.array([m, 0.0])))
            found += [(2, s, kp - views[-1][1], len(views) - 1, None) for win in border
                      for s, kp in self._finder.detect(views[-1][0], (win[0] + m, win[1], win[2] + m, win[3]))
                      if s >= self.small_windows_min_score]
        if any(self.discover_pad):
            left, top, right, bottom = (round(f * h) for f in self.discover_pad)
            canvas = np.pad(rgb, ((top, bottom), (left, right), (0, 0)), mode="edge")
            views.append((np.ascontiguousarray(canvas), np.array([left, top], float)))
            found += [(2, s, kp - views[-1][1], len(views) - 1, None)
                      for s, kp in self._finder.detect(canvas, (0, 0, canvas.shape[1], canvas.shape[0]))]
        if self.discover_net:
            found += self._net_candidates(image, border_view)
        found.sort(key=lambda d: (d[0], -d[1]))
        boxes, new, tried, shadowed = list(known), [], [], set()
        limit = self.max_people if limit is None else limit
        for kind, score, kp, src, net_box in found:
            if len(new) >= limit:
                break
            size = math.hypot(*(kp[1] - kp[0]))
            # the same person seen again in another window (hips and shoulders within a fifth of its size): no
            # landmark run (the whole frame's windows come first: a half-size window's poorer answer on a person
            # must not hide theirs)
            # (CenterNet's candidates are all looked at: their region differs from the detector's)
            if kind != 3 and any(np.hypot(*(kp[0] - t[0])) < 0.2 * size and np.hypot(*(kp[2] - t[2])) < 0.2 * size
                                 for t in tried):
                continue
            tried.append(kp)
            inside = [i for i, b in enumerate(known) if all(b[0] <= x <= b[2] and b[1] <= y <= b[3]
                                                            for x, y in (kp[0], kp[2]))]
            if inside and (len(inside) > 1 or inside[0] in shadowed):
                continue
            view, off = views[src]
            # CenterNet's box gives no body scale: its region is tried at several sizes until one answers
            sizes = self.net_roi_sizes if kind == 3 else (None,)
            if net_box is not None and any(_overlap(net_box, b) >= 0.5 for b in boxes):
                continue
            # a confident detection may be a person seen from afar (20-40 px tall)
            confident = score >= (self.net_small_score if kind == 3 else self.small_people_min_score)
            min_px = self.small_people_min_px if confident else self.min_seen_px
            for f in sizes:
                roi = kp if f is None else _resized_region(kp, f)
                res = self._finder.landmarks(view, roi + off)
                if res is None:
                    continue
                res = (res[0], res[1] - off, res[2])
                cand, box = self._person(-1, *res, shape=image.shape)
                tall = float(np.ptp(res[1], axis=0).max()) >= self.discover_min_height * h
                if not (self._plausible(cand, min_px) and tall and _upright_body(res[1], self.discover_max_torso)):
                    res = None
                    continue
                if src == border_view and not _cut(res[1], w):
                    res = None  # the border windows look for people cut by the left or right border
                    continue
                if net_box is not None and not _within(cand.keypoints_px, net_box, self.net_agree):
                    res = None  # the landmarks answered on something else than the detector's person
                    continue
                break
            if res is None:
                continue
            same = inside or [i for i, b in enumerate(known) if i not in shadowed and _overlap(box, b) >= 0.5]
            if same:
                # a known person (a HOG box is often narrower or shifted): its landmarks' box keeps the detector's
                # other answers about it (a hand, the head alone) from counting as new people
                shadowed.add(same[0])
                boxes.append(box)
            elif all(_overlap(box, b) < 0.5 for b in boxes):
                boxes.append(box)
                new.append((box, res, min_px))
        return new

    def _net_candidates(self, image, border_view: int = -1) -> list[tuple]:
        """CenterNet's person boxes as discovery candidates, checked after BlazePose's own: (3, score, keypoints, view,
        box), the keypoints laid out as the detector's (mid-hip at the box centre, a size point half the box's longer
        side above it, mid-shoulder: the landmark model's region is then a square of 1.25 times that side about the
        centre). A box reaching past the left or right border is seen in the ``border_view`` (the frame on a black
        margin; none: left out), about its centre and then about the border (:func:`_box_regions`)."""
        if self._net is None:
            from sitepose.ergonomics.backends.centernet import CenterNetPeopleDetector

            self._net = CenterNetPeopleDetector(self.net_min_score)
        out, w = [], image.shape[1]
        for score, box in self._net(image):  # type: ignore[operator]
            cut = box[0] < 0 or box[2] > w
            if cut and border_view < 0:
                continue
            out += [(3, score, kp, border_view if cut else 0, box) for kp in _box_regions(box, w, cut)]
        return out

    def _discover(self, image) -> None:
        """Start tracks for the people HOG missed (:meth:`_find`); each keeps discovery's landmarks for this frame.
        The first frame gets every window; later discoveries of a video take turns over the half-size and border
        windows (``discover_spread``), so a discovery frame costs little more than with the frame's windows alone."""
        n = max(int(self.discover_spread), 1)
        part = None if self._frame <= 1 or n == 1 else (self._discoveries % n, n)
        self._discoveries += 1
        for box, res, min_px in self._find(image, [t.box for t in self._tracks], self.max_people - len(self._tracks),
                                           part):
            self._tracks.append(_Track(self._next_id, box, self._new_model(), seed=res, min_px=min_px))
            self._next_id += 1

    @staticmethod
    def _pass(model, crop: np.ndarray, kind: str = "plain"):
        """One pass of BlazePose on a square crop (:func:`crop_pass`): (image landmarks (33, 2) normalised to the
        crop, world (33, 3) m, visibility (33,), segmentation mask or None), or None when it finds nobody."""
        res = model.process(np.ascontiguousarray(crop_pass(crop, kind)[:, :, ::-1]))
        if res.pose_world_landmarks is None or res.pose_landmarks is None:
            return None
        nrm, world, vis = pass_to_crop(kind, [[p.x, p.y] for p in res.pose_landmarks.landmark],
                                       [[p.x, p.y, p.z] for p in res.pose_world_landmarks.landmark],
                                       [p.visibility for p in res.pose_landmarks.landmark])
        return nrm, world, vis, getattr(res, "segmentation_mask", None)

    def _bent(self, track: _Track, crop: np.ndarray):
        """A track's answer on its crop with ``bent_passes``: the pass that won the last comparison (``track.lead``)
        runs; where its 2D trunk leans at least ``bent_trunk_deg``, every ``bent_every``-th such frame compares all
        passes by how well each skeleton explains the plain pass's segmentation mask (:func:`mask_to_skeleton_px`,
        the plain pass kept on a tie) and the best one leads until the next comparison; an upright answer hands the
        lead back to the plain pass. Where the last frame was bent, every pass runs at once (:meth:`_pool`)."""
        size = crop.shape[0]
        models = {"plain": track.model, **track.passes}
        got: dict = {}

        def run(kinds):
            kinds = [k for k in dict.fromkeys(kinds) if k not in got]
            if not kinds:
                return
            for k in kinds:
                if k not in models:
                    models[k] = track.passes[k] = self._new_model(segmentation=False)
            if len(kinds) == 1:
                got[kinds[0]] = self._pass(models[kinds[0]], crop, kinds[0])
            else:
                got.update(zip(kinds, self._pool().map(lambda k: self._pass(models[k], crop, k), kinds), strict=True))

        # bent at the last frame: the passes are likely to be compared, and all of them run at once, side by side
        due = track.since is not None and track.since + 1 >= self.bent_every
        run([track.lead, *(("plain", *BENT_PASSES) if due else ())])
        if got[track.lead] is None and track.lead != "plain":
            track.lead, track.since = "plain", None
            run(["plain"])
        res = got[track.lead]
        if res is None:
            return None
        if trunk_from_vertical_deg(res[0]) < self.bent_trunk_deg:
            track.lead, track.since = "plain", None
            return res
        if track.since is not None and track.since + 1 < self.bent_every:
            track.since += 1
            return res
        track.since = 0
        run(["plain"])
        if got["plain"] is None or got["plain"][3] is None:
            return res
        run(BENT_PASSES)
        mask = got["plain"][3]
        best, score = "plain", mask_to_skeleton_px(from_mediapipe33(got["plain"][0] * size)[0], mask)
        for kind in BENT_PASSES:
            if got[kind] is not None:
                s = mask_to_skeleton_px(from_mediapipe33(got[kind][0] * size)[0], mask)
                if s < score:
                    best, score = kind, s
        track.lead = best
        return got[best]

    def _pool(self):
        """Threads for the bent passes: each pass is its own BlazePose graph, which runs outside the GIL, so the
        passes of a frame run side by side on the cores (on 2 cores 4 passes took 67 ms against 121 ms one after
        another)."""
        if self._threads is None:
            from concurrent.futures import ThreadPoolExecutor

            self._threads = ThreadPoolExecutor(1 + len(BENT_PASSES), thread_name_prefix="bent-pass")
        return self._threads

    def _run(self, model, image, box, margin: float = 0.65, track: _Track | None = None):
        """BlazePose on a square crop about ``box``: the box is clipped to the image first (BlazePose predicts the
        hidden parts of a person cut by the frame, and a crop centred on predicted legs below the image would cut
        off the head), and the square is padded where it extends past the image, so the person keeps the scale and
        centre the model expects. With a ``track`` (``bent_passes``), its bent passes run as :meth:`_bent` says."""
        h, w = image.shape[:2]
        x0, y0, x1, y1 = clip_box(box, w, h)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, margin * max(x1 - x0, y1 - y0)
        size = max(round(2 * half), 16)
        bx0, by0 = round(cx - half), round(cy - half)
        crop = padded_crop(image, bx0, by0, size)
        res = self._pass(model, crop) if track is None else self._bent(track, crop)
        if res is None:
            return None
        nrm, world, vis, _ = res
        return world, nrm * size + np.array([bx0, by0], float), vis

    def _follow(self, view: np.ndarray, track: _Track):
        """(person, box) from the landmark model alone in the region of the track's last landmarks (about their box,
        :func:`_box_regions`, at 1.25, 2 and 1 times its longer side: ``net_roi_sizes``), as BlazePose's own tracking
        takes its next region from the last landmarks; None unless a plausible person overlaps the track's box by
        half. It stands in where the track's model finds nobody on its crop (a small or close-up person) and for a
        person cut by a side border, whose crop about the part inside the image squeezes the body."""
        if self._finder is None:
            self._finder = _BlazePoseGraphs(self.discover_min_score)
        lm, w = track.last, view.shape[1]
        rgb = np.ascontiguousarray(view[:, :, ::-1])
        for kp in _box_regions((*lm.min(axis=0), *lm.max(axis=0)), w, _cut(lm, w)):
            for f in self.net_roi_sizes:
                res = self._finder.landmarks(rgb, _resized_region(kp, f))
                if res is None:
                    continue
                person, box = self._person(track.tid, *res, shape=view.shape)
                if self._plausible(person, track.min_px) and _overlap(box, track.box) >= 0.5:
                    return person, box
        return None

    def _person(self, tid, world, img, vis, shape=None) -> tuple[BlazePosePerson, tuple]:
        """The 18 joints of one BlazePose result; a joint whose visibility is below ``min_visibility``, or whose
        landmark lies outside the image, is not seen: NaN in ``joints_m`` and ``keypoints_px`` (its confidence
        kept), so no angle is measured from it."""
        seen = vis >= self.min_visibility
        if shape is not None:
            h, w = shape[:2]
            seen &= (img[:, 0] >= 0) & (img[:, 0] <= w - 1) & (img[:, 1] >= 0) & (img[:, 1] <= h - 1)
        j, _ = from_mediapipe33(to_level_world(world, self.pitch_down_deg, self.world_from_camera_rot))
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
        return BlazePosePerson(j, kp, conf[:, 0], box, tid, kp_all, np.asarray(img, float).copy(),
                               np.asarray(world, float).copy(), np.asarray(vis, float).copy()), box

    def _plausible(self, person: PersonPose3D, min_px: float | None = None) -> bool:
        """A result is a person when at least ``min_seen_joints`` joints are seen and the seen joints span at least
        ``min_px`` (``min_seen_px`` unless given; BlazePose answers with a few low-visibility landmarks on
        clutter)."""
        kp = person.keypoints_px[np.isfinite(person.keypoints_px).all(axis=1)]
        min_px = self.min_seen_px if min_px is None else min_px
        return len(kp) >= self.min_seen_joints and float(np.ptp(kp, axis=0).max()) >= min_px

    def __call__(self, image: np.ndarray) -> list[PersonPose3D]:
        """Poses of the people in one BGR frame (tracks carry over between calls)."""
        k = self._frame
        # HOG, and discovery while nobody is tracked, every ``detect_every`` frames (on every frame of an empty
        # scene they cost 200 ms a frame)
        detect = k % self.detect_every == 0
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
        out, w = [], image.shape[1]
        boxes = {t.tid: t.box for t in self._tracks}
        fill = image[::8, ::8].reshape(-1, image.shape[-1]).mean(axis=0).astype(image.dtype)
        for t in list(self._tracks):
            view = mask_others(image, t.box, [b for i, b in boxes.items() if i != t.tid], fill)
            res = None
            margins = self.crop_margins
            if self.bent_margin is not None and t.since is not None:  # since: set by the bent passes alone
                margins = (self.bent_margin, *margins)   # a bent person's crop: see lab note 2026-12-25-bent-crop
            for margin in margins:  # BlazePose's detector is sensitive to the crop's scale: retry
                res = self._run(t.model, view, t.box, margin, t if self.bent_passes else None)
                if res is not None:
                    break
            person, box = self._person(t.tid, *res, shape=image.shape) if res is not None else (None, None)
            if t.seed is not None:
                seed, seed_box = self._person(t.tid, *t.seed, shape=image.shape)
                if (person is None or not self._plausible(person, t.min_px) or _overlap(box, seed_box) < 0.5
                        or _cut(t.seed[1], w)):
                    # the track's own model missed on its first crop, or answered on something else, or the person
                    # is cut by a side border (the crop about the part inside the image is off the body's centre,
                    # and BlazePose's detector there squeezes the body; discovery's region is about the border):
                    # discovery's landmarks of this frame stand in
                    person, box = seed, seed_box
            t.seed = None
            lost = person is None or not self._plausible(person, t.min_px) or _overlap(box, t.box) < 0.5
            if self.follow and t.last is not None and (lost or _cut(t.last, w)):
                followed = self._follow(view, t)
                if followed is not None:
                    person, box = followed
            if person is None or not self._plausible(person, t.min_px):
                t.misses += 1
                if t.misses > self.max_misses:
                    t.close()
                    self._tracks.remove(t)
                continue
            t.misses = 0
            t.box = _no_collapse(box, t.box)
            t.last = person.landmarks_px
            out.append(person)
        # two tracks on one person: keep the older
        for a in list(self._tracks):
            for b in list(self._tracks):
                if a.tid < b.tid and a in self._tracks and b in self._tracks and _overlap(a.box, b.box) > 0.7:
                    b.close()
                    self._tracks.remove(b)
                    out = [p for p in out if p.track_id != b.tid]
        return out

    def close(self) -> None:
        for t in self._tracks:
            t.close()
        self._tracks.clear()
        if self._finder is not None:
            self._finder.close()
            self._finder = None
        if self._threads is not None:
            self._threads.shutdown()
            self._threads = None


class BlazePosePeopleDetector:
    """Person boxes (x0, y0, x1, y1) px from BlazePose's detector alone (:meth:`MediaPipeBackend.find_people`), a
    drop-in for :class:`~sitepose.ergonomics.backends.detect.HogPeopleDetector`; its model ships in the mediapipe
    wheel, nothing is downloaded."""

    def __init__(self, max_people: int = 6) -> None:
        self._backend = MediaPipeBackend(max_people=max_people, detect_widths_px=(), discover=False, discover_net=False)

    def __call__(self, image) -> list[tuple]:
        return self._backend.find_people(image)

    def close(self) -> None:
        self._backend.close()
