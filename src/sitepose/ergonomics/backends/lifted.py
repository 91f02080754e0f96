"""MediaPipe's 2D joints lifted to 3D by the project's 2D-to-3D network (:mod:`sitepose.ergonomics.backends.torch`),
in place of MediaPipe's own world landmarks; joints MediaPipe did not see stay NaN.

The lifter sees the 18 2D joints of every person (BlazePose predicts hidden ones too), and the shipped one also
BlazePose's 33 landmarks (``landmarks_px``: face, hands and feet, the cues to which way a person faces), normalised
by the camera's
intrinsics: a calibrated camera's (``camera_K`` with its image size and distortion, scaled to the frames' size;
the 2D is undistorted first), else the focal length ``focal_px`` or ``focal_frac`` x the image width (0.86: a
phone's main camera, about 60 deg horizontal field of view) with the principal point at the image centre.

References
----------
Martinez J. et al. (2017), A simple yet effective baseline for 3D human pose estimation, ICCV.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from sitepose.ergonomics.backends.base import PersonPose3D, to_level_world

__all__ = ["LiftedBackend"]


class LiftedBackend:
    """Wraps a person backend (default :class:`~sitepose.ergonomics.backends.mediapipe.MediaPipeBackend`) and
    replaces each person's 3D joints by the lifter's (default the one shipped with sitepose, trained on renders of
    the 14 activities with MediaPipe's 2D error: ``docs/ergonomics.md``)."""

    def __init__(self, model_path: str | Path | None = None, backend=None, focal_px: float | None = None,
                 focal_frac: float = 0.86, pitch_down_deg: float = 0.0, camera_K=None, camera_size_px=None,
                 dist=(), world_from_camera_rot=None) -> None:
        from sitepose.ergonomics.backends.torch import BUILTIN_LIFTER, load_lifter

        self.model = load_lifter(BUILTIN_LIFTER if model_path is None else model_path)
        if backend is None:
            from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend

            backend = MediaPipeBackend(pitch_down_deg=pitch_down_deg)
        self.backend, self.focal_px, self.focal_frac = backend, focal_px, focal_frac
        self.pitch_down_deg = pitch_down_deg
        self.camera_K = None if camera_K is None else np.asarray(camera_K, float)
        self.camera_size_px = camera_size_px          # (width, height) the calibration was made at
        self.dist = np.asarray(dist, float)
        self.world_from_camera_rot = world_from_camera_rot    # measured pitch and roll, in place of pitch_down_deg

    def intrinsics(self, image_shape) -> np.ndarray:
        """The 3 x 3 intrinsics for frames of ``image_shape``; InputError when a calibrated camera's image size
        has another aspect ratio than the frames'."""
        h, w = image_shape[:2]
        if self.camera_K is not None:
            K = self.camera_K.copy()
            if self.camera_size_px and self.camera_size_px[0] and self.camera_size_px[1]:
                cw, ch = self.camera_size_px
                if abs(w / cw - h / ch) > 0.01 * w / cw:
                    from sitepose.errors import InputError

                    raise InputError(f"camera: calibrated at {cw}x{ch} px, the frames are {w}x{h} px (another "
                                     "aspect ratio: a crop, not a scale)")
                K[:2] *= w / cw
            return K
        f = self.focal_px or self.focal_frac * w
        return np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])

    @property
    def reads_landmarks(self) -> bool:
        """The lifter reads BlazePose's 33 landmarks beside the 18 joints."""
        from sitepose.ergonomics.backends.torch import INPUTS_LANDMARKS

        return self.model.config.inputs == INPUTS_LANDMARKS

    def lift_camera(self, keypoints_px, image_shape, landmarks_px=None) -> np.ndarray:
        """Root-relative camera-frame joints (N, 18, 3) m from (N, 18, 2) px (and (N, 33, 2) landmarks px for a
        lifter reading them)."""
        from sitepose.ergonomics.backends.torch import lift

        K = self.intrinsics(image_shape)

        def undistort(px):
            px = np.asarray(px, float)
            if self.dist.size and np.any(self.dist):
                import cv2

                return cv2.undistortPoints(px.reshape(-1, 1, 2), K, self.dist, P=K).reshape(px.shape)
            return px

        kp = undistort(keypoints_px)
        lm = undistort(landmarks_px) if landmarks_px is not None and self.reads_landmarks else None
        return lift(self.model, kp, np.broadcast_to(K, (len(kp), 3, 3)), lm)

    def to_world(self, joints_cam) -> np.ndarray:
        """Camera-frame joints to the level z-up frame of :class:`PersonPose3D`."""
        return to_level_world(joints_cam, self.pitch_down_deg, self.world_from_camera_rot)

    def __call__(self, image) -> list[PersonPose3D]:
        people = self.backend(image)
        need_lm = self.reads_landmarks
        todo = [p for p in people if p.keypoints_pred_px is not None and np.isfinite(p.keypoints_pred_px).all()
                and (not need_lm or (getattr(p, "landmarks_px", None) is not None
                                     and np.isfinite(p.landmarks_px).all()))]
        if not todo:
            return people
        cam = self.lift_camera(np.stack([p.keypoints_pred_px for p in todo]), image.shape,
                               np.stack([p.landmarks_px for p in todo]) if need_lm else None)
        lifted = {id(p): self.to_world(c) for p, c in zip(todo, cam, strict=True)}
        out = []
        for p in people:
            if id(p) in lifted:
                j = lifted[id(p)]
                j[~np.isfinite(np.asarray(p.joints_m, float)).all(axis=1)] = np.nan  # not seen stays not seen
                p = replace(p, joints_m=j)
            out.append(p)
        return out

    def close(self) -> None:
        self.backend.close()
