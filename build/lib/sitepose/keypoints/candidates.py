"""Several candidates per keypoint and the combination of them that the excavator model explains.

A keypoint network's top heatmap peak is grossly wrong where the joint is hidden or a second machine's same joint
shows in the crop; the right answer is then often its second or third peak, or the detector's own estimate of the
keypoint (its centre offsets). :func:`choose_candidates` tries combinations of candidates (RANSAC-style: each
hypothesis, four points or three with one left out, is fitted with the kinematic model, whose joint limits and
ground plane reject poses no machine can take) and keeps the one whose fitted pose lands on the most candidate
confidence. A keypoint that no candidate explains is treated as occluded: its position is the fitted pose's
projection, and it is flagged.

Written by hand: no library does consensus over discrete per-point candidate sets with a kinematic model.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import MachineGeometry
from sitepose.core.transforms import RigidTransform
from sitepose.errors import InputError
from sitepose.keypoints.heatmaps import decode_heatmaps
from sitepose.keypoints.kinematic_fit import KinematicFit, fit_excavator

__all__ = ["Candidates", "Choice", "choose_candidates", "heatmap_peaks"]


def heatmap_peaks(heatmaps, max_peaks: int = 3, min_ratio: float = 0.1,
                  window_px: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """The strongest local maxima of each heatmap (K, H, W), best first, sub-pixel refined.

    Returns points (K, max_peaks, 2) in heatmap pixels (NaN where a map has fewer peaks) and their values
    (K, max_peaks) (0 there). A peak must be the maximum of its ``window_px`` square and at least ``min_ratio``
    of its map's highest value; the first peak is exactly :func:`decode_heatmaps`' point.
    """
    h = np.asarray(heatmaps, dtype=np.float32)
    if h.ndim != 3:
        raise InputError(f"heatmaps: expected shape (K, H, W), got {h.shape}")
    if max_peaks < 1 or window_px < 3 or window_px % 2 == 0:
        raise InputError(f"max_peaks, window_px: need >= 1 and an odd window >= 3, got {max_peaks}, {window_px}")
    k_maps = len(h)
    pts = np.full((k_maps, max_peaks, 2), np.nan)
    val = np.zeros((k_maps, max_peaks))
    first, first_val = decode_heatmaps(h)
    kernel = np.ones((window_px, window_px), np.uint8)
    for k in range(k_maps):
        m = h[k]
        top = float(m.max())
        if not top > 0:
            continue
        pts[k, 0], val[k, 0] = first[k], first_val[k]
        peak = (m == cv2.dilate(m, kernel)) & (m >= min_ratio * top)
        ys, xs = np.nonzero(peak)
        order = np.argsort(-m[ys, xs])
        j = 1
        iy0, ix0 = np.unravel_index(int(m.argmax()), m.shape)
        for i in order:
            if j >= max_peaks:
                break
            y, x = int(ys[i]), int(xs[i])
            if (y, x) == (iy0, ix0):
                continue
            patch = np.full((3, 3), 1e-10, np.float32)
            y0, x0 = max(y - 1, 0), max(x - 1, 0)
            sub = m[y0:y + 2, x0:x + 2]
            patch[y0 - (y - 1):y0 - (y - 1) + sub.shape[0], x0 - (x - 1):x0 - (x - 1) + sub.shape[1]] = sub
            (d,), _ = decode_heatmaps(patch[None])
            pts[k, j] = [x + d[0] - 1, y + d[1] - 1]
            val[k, j] = m[y, x]
            j += 1
    return pts, val


@dataclass(frozen=True)
class Candidates:
    """Candidate positions of each of the four keypoints: ``points_px`` (4, M, 2) image px (NaN: none),
    ``scores`` (4, M) in [0, 1], ``sources`` (M,) names of the columns (e.g. heatmap_1, heatmap_2, detector)."""

    points_px: np.ndarray
    scores: np.ndarray
    sources: tuple[str, ...]


@dataclass(frozen=True)
class Choice:
    """The chosen combination: ``points_px`` (4, 2) (a chosen candidate, or the fit's projection where
    ``occluded``), ``confidence`` (4,) (the chosen candidate's score, 0 where occluded), ``source`` (4,) the
    chosen column's name or "predicted", the final ``fit``, and how many hypotheses were fitted."""

    points_px: np.ndarray
    confidence: np.ndarray
    occluded: np.ndarray
    source: tuple[str, ...]
    fit: KinematicFit
    n_hypotheses: int


def _weights(c: Candidates, prior_px, side_px: float, prior_sigma: float) -> np.ndarray:
    w = np.where(np.isfinite(c.points_px).all(-1), np.clip(c.scores, 0, 1), 0.0)
    if prior_px is not None:
        p = np.asarray(prior_px, float).reshape(4, 1, 2)
        d = np.linalg.norm(c.points_px - p, axis=-1)
        near = np.exp(-0.5 * (d / (prior_sigma * side_px)) ** 2)
        w = np.where(np.isfinite(p).all(-1), w * np.nan_to_num(near), w)
    return w


def choose_candidates(cands: Candidates, camera: PinholeCamera, world_from_camera: RigidTransform,
                      geometry: MachineGeometry, side_px: float, *, inlier_frac: float = 0.05,
                      max_hypotheses: int = 9, min_score: float = 0.05, prior_px=None,
                      prior_sigma: float = 0.15) -> Choice:
    """The candidate combination the excavator model explains best, fitted; see the module docstring.

    Hypotheses, each one kinematic fit (whose joint limits and ground plane are the constraints): first each
    keypoint's best candidate; where a point of it lies more than the inlier radius from the fitted pose, the
    same with one keypoint's candidate swapped for another (the worst-fitted keypoints first, until one
    hypothesis has every keypoint an inlier), and where none has, the three-point fits leaving one keypoint out.
    The hypothesis with the lowest MSAC cost wins (each keypoint's distance from the fitted pose to its nearest
    candidate, truncated at the inlier radius, squared and summed; ties: the one fitted on more points, then the
    larger summed score); a keypoint with no inlier candidate is occluded. Typically one fit; at most
    ``max_hypotheses``.

    Parameters
    ----------
    cands : the four keypoints' candidates; columns named ``detector*`` are tried only where no heatmap
        candidate is an inlier.
    side_px : the machine's box side, px: the inlier radius is ``inlier_frac`` of it.
    min_score : candidates below it are not used.
    prior_px : (4, 2) where the keypoints are believed to be (the detector's own keypoints): for the order of
        trial and the choice among equally good hypotheses each candidate's score is weighted by a Gaussian of its
        distance from it, sigma ``prior_sigma`` box sides, so a peak on another machine's joint is tried after
        one on this machine's.
    """
    if not (side_px > 0 and 0 < inlier_frac < 1 and max_hypotheses >= 1):
        raise InputError(f"side_px, inlier_frac, max_hypotheses: need > 0, in (0, 1), >= 1; got {side_px}, "
                         f"{inlier_frac}, {max_hypotheses}")
    w = _weights(cands, None, side_px, prior_sigma)
    w = np.where(w >= min_score, w, 0.0)
    near_prior = _weights(cands, prior_px, side_px, prior_sigma) if prior_px is not None else w
    is_det = np.array([n.startswith("detector") for n in cands.sources])
    # Ranking key (which candidate to try first and report): heatmap candidates before the detector's, then by
    # the prior-weighted score. The fits weight each point by its own score.
    rank = np.where(w > 0, near_prior + np.where(is_det, 0.0, 1.0), -1.0)
    tau = inlier_frac * side_px
    fits: dict[tuple, tuple] = {}

    def run(combo: tuple) -> tuple:
        if combo in fits or len(fits) >= max_hypotheses:
            return fits.get(combo)
        pts = np.array([cands.points_px[k, c] if c is not None else [np.nan, np.nan] for k, c in enumerate(combo)])
        conf = np.array([w[k, c] if c is not None else 0.0 for k, c in enumerate(combo)])
        f = fit_excavator(pts, camera, world_from_camera, geometry, conf)
        if not np.isfinite(f.rms_px):
            fits[combo] = None
            return None
        proj = camera.project(f.keypoints_cam_m)
        d = np.linalg.norm(cands.points_px - proj[:, None], axis=-1)                 # (4, M)
        inl = np.isfinite(d) & (np.nan_to_num(d, nan=np.inf) < tau) & (w > 0)
        pick = [int(np.argmax(np.where(inl[k], rank[k], -2.0))) if inl[k].any() else None for k in range(4)]
        n_used = sum(c is not None for c in combo)
        # MSAC (Torr & Zisserman 2000): truncated squared distance of each keypoint to its nearest candidate.
        near = np.nan_to_num(np.where(w > 0, d, np.inf), nan=np.inf).min(1)
        cost = float(np.minimum(near, tau) @ np.minimum(near, tau)) / tau**2
        score = (-round(cost, 6), n_used, sum(rank[k, p] for k, p in enumerate(pick) if p is not None))
        fits[combo] = (score, f, proj, pick, d)
        return fits[combo]

    first = tuple(int(np.argmax(rank[k])) if rank[k].max() > 0 else None for k in range(4))
    if sum(c is not None for c in first) >= 3:
        h0 = run(first)
        if h0 is not None and all(p is not None for p in h0[3]) and tuple(h0[3]) == first:
            return _choice(cands, h0, len(fits))
        resid = np.array([h0[4][k, c] if h0 is not None and c is not None else np.inf for k, c in enumerate(first)])
        order = np.argsort(-np.nan_to_num(resid, nan=np.inf))
        for k in order:                           # swap in each other candidate of the worst keypoints first
            for j in np.argsort(-rank[k]):
                if rank[k, j] > 0 and j != first[k]:
                    run(tuple(int(j) if i == k else c for i, c in enumerate(first)))
            if any(h is not None and all(p is not None for p in h[3]) for h in fits.values()):
                break
        else:
            for k in order:                       # no four-point consensus: leave each keypoint out
                three = tuple(None if i == k else c for i, c in enumerate(first))
                if sum(c is not None for c in three) >= 3:
                    run(three)
    else:
        run(first)
    done = [h for h in fits.values() if h is not None]
    if not done:
        f = fit_excavator(cands.points_px[:, 0], camera, world_from_camera, geometry, np.nan_to_num(cands.scores[:, 0]))
        return Choice(cands.points_px[:, 0].copy(), np.nan_to_num(cands.scores[:, 0]), np.zeros(4, bool),
                      tuple(cands.sources[0] for _ in range(4)), f, len(fits) + 1)
    return _choice(cands, max(done, key=lambda h: h[0]), len(fits))


def _choice(cands: Candidates, hyp: tuple, n_fit: int) -> Choice:
    _, f, proj, pick, _ = hyp
    occluded = np.array([p is None for p in pick])
    points = np.array([proj[k] if p is None else cands.points_px[k, p] for k, p in enumerate(pick)])
    conf = np.array([0.0 if p is None else float(cands.scores[k, p]) for k, p in enumerate(pick)])
    source = tuple("predicted" if p is None else cands.sources[p] for p in pick)
    return Choice(points, conf, occluded, source, f, n_fit)
