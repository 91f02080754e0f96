"""Accuracy metrics of the study: MPJPE (Eq. 6), PA-MPJPE, and per-parameter mean/std of absolute differences.

References
----------
Kim W. et al. (2023), CP3D (Eq. 4-6; Tables 8-12). Umeyama S. (1991), Least-squares estimation of transformation
parameters between two point patterns, IEEE TPAMI 13(4):376-380 (the similarity alignment of PA-MPJPE).
"""

from __future__ import annotations

import numpy as np

from sitepose.core.skeleton import JOINTS
from sitepose.errors import InputError

__all__ = ["ERA_PARAMETERS", "ergo_tables", "mpjpe_mm", "pa_mpjpe_mm", "parameter_differences", "procrustes_align"]

_PELVIS = JOINTS.index("pelvis")

ERA_PARAMETERS = ("neck_flexion_deg", "trunk_flexion_deg", "knee_flexion_deg", "upper_arm_flexion_deg",
                  "lower_arm_flexion_deg", "wrist_flexion_deg")
"""The ergonomic-risk-assessment parameters compared per activity (study's Tables 9-12), plus the scores."""


def _pair(pred, gt):
    p, g = np.asarray(pred, float), np.asarray(gt, float)
    if p.shape != g.shape or p.ndim != 3 or p.shape[-1] != 3:
        raise InputError(f"pred/gt: expected equal shapes (N, J, 3), got {p.shape} and {g.shape}")
    return p, g


def mpjpe_mm(pred_m, gt_m, root_relative: bool = True) -> np.ndarray:
    """Mean per-joint position error (mm) of each pose, Eq. (6); pelvis-aligned when ``root_relative``.

    Parameters
    ----------
    pred_m, gt_m : (N, 18, 3) joints in metres, same frame.

    Returns
    -------
    (N,) mm.
    """
    p, g = _pair(pred_m, gt_m)
    if root_relative:
        p = p - p[:, _PELVIS:_PELVIS + 1]
        g = g - g[:, _PELVIS:_PELVIS + 1]
    return 1000.0 * np.linalg.norm(p - g, axis=-1).mean(-1)  # Eq. (6)


def procrustes_align(pred_m, gt_m) -> np.ndarray:
    """Each predicted pose mapped onto its truth by the best similarity transform (Umeyama 1991), batched SVD.

    Only the joints finite in both poses take part (a joint not seen is NaN); those not seen stay NaN.
    """
    p, g = _pair(pred_m, gt_m)
    ok = np.isfinite(p).all(-1) & np.isfinite(g).all(-1)  # (N, J)
    w = ok[..., None].astype(float)
    n = np.maximum(ok.sum(1), 1)[:, None, None].astype(float)
    p0, g0 = np.where(w > 0, p, 0.0), np.where(w > 0, g, 0.0)
    mp, mg = (p0 * w).sum(1, keepdims=True) / n, (g0 * w).sum(1, keepdims=True) / n
    x, y = (p0 - mp) * w, (g0 - mg) * w
    cov = np.einsum("nji,njk->nik", y, x) / n
    u, s, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones_like(s)
    fix[:, -1] = d
    r = u @ (fix[:, :, None] * vt)
    var = (x ** 2).sum((1, 2)) / n[:, 0, 0]
    scale = (s * fix).sum(1) / np.maximum(var, 1e-12)
    out = scale[:, None, None] * np.einsum("nik,njk->nji", r, p0 - mp) + mg
    return np.where(np.isfinite(p).all(-1, keepdims=True), out, np.nan)


def pa_mpjpe_mm(pred_m, gt_m) -> np.ndarray:
    """MPJPE (mm) after Procrustes (similarity) alignment of each pose, over the joints seen in both (NaN when a
    pose has fewer than three)."""
    p, g = _pair(pred_m, gt_m)
    err = np.linalg.norm(procrustes_align(p, g) - g, axis=-1)  # (N, J), NaN where not seen
    ok = np.isfinite(err)
    mean = np.where(ok, err, 0.0).sum(-1) / np.maximum(ok.sum(-1), 1)
    return np.where(ok.sum(-1) >= 3, 1000.0 * mean, np.nan)


def parameter_differences(pred: dict, gt: dict, groups=None) -> dict:
    """Mean and standard deviation of |pred - gt| (Eq. 4, 5) per parameter and per group (activity).

    Parameters
    ----------
    pred, gt : mapping of parameter name to (N,) arrays (the same names in both).
    groups : (N,) labels (activities); None puts every pose in group "all".

    Returns
    -------
    {group: {parameter: {"mean": .., "std": .., "n": ..}}}, with an "all" group.
    """
    names = [k for k in pred if k in gt]
    n = len(np.asarray(pred[names[0]])) if names else 0
    labels = np.asarray(["all"] * n if groups is None else groups)
    out = {}
    for grp in [*sorted(set(labels.tolist()) - {"all"}), "all"]:
        sel = np.ones(n, bool) if grp == "all" else labels == grp
        out[grp] = {}
        for k in names:
            diff = np.abs(np.asarray(pred[k], float)[sel] - np.asarray(gt[k], float)[sel])
            diff = diff[np.isfinite(diff)]
            out[grp][k] = {"mean": float(diff.mean()) if diff.size else None,  # Eq. (4)
                           "std": float(diff.std()) if diff.size else None,    # Eq. (5)
                           "n": int(diff.size)}
    return out


def ergo_tables(pred_joints_m, gt_joints_m, pred_scored, gt_scored, activities=None) -> dict:
    """The study's evaluation tables, in its layout (rows: activities; columns: parameters).

    ``table8``: MPJPE and PA-MPJPE (mm) per activity; ``table9``/``table10``: mean / std of absolute differences of
    the REBA parameters (deg; worse of the two sides each); ``table11``/``table12``: the same for the REBA and
    RULA scores and the RULA parts. ``pred_scored``/``gt_scored`` are :class:`~sitepose.ergonomics.scoring.ScoredPoses`.
    """
    n = len(pred_joints_m)
    acts = np.asarray(["all"] * n if activities is None else activities)
    e = mpjpe_mm(pred_joints_m, gt_joints_m)
    pa = pa_mpjpe_mm(pred_joints_m, gt_joints_m)
    groups = [*sorted(set(acts.tolist()) - {"all"}), "all"]
    table8 = [{"activity": g, "n": int((acts == g).sum() if g != "all" else n),
               "mpjpe_mm": float(e[(acts == g) | (g == "all")].mean()),
               "pa_mpjpe_mm": float(pa[(acts == g) | (g == "all")].mean())} for g in groups]

    def params(scored):
        """Each parameter as (N,) for the trunk and neck, (2, N) left/right for the limbs (both sides count)."""
        d = {}
        for k in ERA_PARAMETERS:
            vals = [np.asarray(scored.inputs[s]["reba"][k], float) for s in ("left", "right")]
            d[k] = vals[0] if k in ("neck_flexion_deg", "trunk_flexion_deg") else np.stack(vals)
        return d

    pp, gp = params(pred_scored), params(gt_scored)
    per = {}
    for k in ERA_PARAMETERS:
        labels = acts if pp[k].ndim == 1 else np.tile(acts, 2)
        per[k] = parameter_differences({k: pp[k].ravel()}, {k: gp[k].ravel()}, labels)
    scores_p = {"reba": pred_scored.worse("reba")[0], "rula": pred_scored.worse("rula")[0]}
    scores_g = {"reba": gt_scored.worse("reba")[0], "rula": gt_scored.worse("rula")[0]}
    sd = parameter_differences(scores_p, scores_g, acts)

    def rows(src, stat, keys):
        return [{"activity": g, **{k: src(k)[g][k][stat] for k in keys}} for g in groups]

    return {"table8": table8,
            "table9": rows(lambda k: per[k], "mean", ERA_PARAMETERS),
            "table10": rows(lambda k: per[k], "std", ERA_PARAMETERS),
            "table11": rows(lambda k: sd, "mean", ("reba", "rula")),
            "table12": rows(lambda k: sd, "std", ("reba", "rula"))}
