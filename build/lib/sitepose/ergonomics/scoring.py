"""From 3D joints to REBA and RULA for many poses at once, and the per-pose JSON record of the score contract.

Joints that were not seen (NaN: below the backend's visibility threshold, or absent from the source layout, such as
COCO-17's hands) are not measured: every angle that needs one is NaN (``null`` in JSON) and named in
``not_observed``. The scores are then a range over every value the unseen inputs could take: ``score_best`` fills
each with its neutral value, ``score_worst`` with the value of highest part score
(:data:`~sitepose.ergonomics.joint_angles.UNSEEN_FILL`). The single ``score`` is the worst case, as a cautious
assessor would report, and the part scores and table values shown are those of the worst case; ``assumed`` lists
the inputs it rests on. With every joint seen, best = worst = score.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.ergonomics.joint_angles import (
    NOT_OBSERVED,
    AngleThresholds,
    ErgoContext,
    inputs_from_angles,
    measure_angles,
)
from sitepose.ergonomics.reba import REBA_RISK, reba_arrays
from sitepose.ergonomics.rula import RULA_ACTION, rula_arrays
from sitepose.ergonomics.tables import NEUTRAL_TOL_DEG

__all__ = ["ScoredPoses", "score_angles", "score_joints"]


@dataclass(frozen=True)
class ScoredPoses:
    """Scores of N poses: per side REBA/RULA part scores and tables, the inputs used, the measured angles."""

    angles: dict          # measure_angles output, (N,) arrays
    inputs: dict          # worst case: {"left": {"reba": .., "rula": ..}, "right": .., "observed": ..}
    reba: dict            # worst case: {"left": {field: (N,)}, "right": ..}
    rula: dict
    reba_best: dict | None = None   # the same with unseen inputs at their best (neutral) value
    rula_best: dict | None = None

    @property
    def n(self) -> int:
        return int(np.shape(self.reba["left"]["score"])[0]) if np.ndim(self.reba["left"]["score"]) else 1

    def worse(self, method: str) -> tuple[np.ndarray, np.ndarray]:
        """(score (N,), side (N,) 'left'/'right') of the worse side; right on a tie."""
        d = self.reba if method == "reba" else self.rula
        left, right = np.asarray(d["left"]["score"]), np.asarray(d["right"]["score"])
        return np.maximum(left, right), np.where(left > right, "left", "right")

    def assumed(self, i: int, side: str, method: str) -> list[str]:
        """The measured inputs of one side and method that were not seen in pose ``i`` (their values assumed)."""
        other = "l_" if side == "right" else "r_"
        skip = "lower_arm_across_midline_or_out" if method == "reba" else "knee_flexion_deg"
        return sorted(k for k, v in self.inputs["observed"].items()
                      if not bool(np.asarray(v)[i]) and not k.startswith(other) and not k.endswith(skip))

    def record(self, i: int) -> dict:
        """The JSON record of pose ``i``: ``reba``, ``rula`` (worse side, both sides) and the ``angles`` used.

        Each method and side carries ``score`` (the worst case over unseen inputs), ``score_best``,
        ``score_worst`` and ``assumed`` (the unseen inputs of that side).
        """
        out = {}
        for method, d, best in (("reba", self.reba, self.reba_best), ("rula", self.rula, self.rula_best)):
            best = best or d
            sides = {s: {k: int(np.asarray(v)[i]) for k, v in d[s].items()} for s in ("left", "right")}
            for s, side in sides.items():
                if method == "reba":
                    side["risk"] = REBA_RISK[side["action_level"]][3]
                else:
                    side["action"] = RULA_ACTION[side["action_level"] - 1][3]
                side["score_best"] = int(np.asarray(best[s]["score"])[i])
                side["score_worst"] = side["score"]
                side["assumed"] = self.assumed(i, s, method)
            side = "left" if sides["left"]["score"] > sides["right"]["score"] else "right"
            top = {**sides[side], "score_best": max(sides["left"]["score_best"], sides["right"]["score_best"]),
                   "assumed": sorted(set(sides["left"]["assumed"]) | set(sides["right"]["assumed"]))}
            out[method] = {**top, "side": side, "left": sides["left"], "right": sides["right"]}
        angles = {}
        for s in ("left", "right"):
            merged = {**self.inputs[s]["reba"], **self.inputs[s]["rula"]}
            angles[s] = {k: _py(np.asarray(v)[i] if np.ndim(v) else v) for k, v in merged.items()}
        angles["measured"] = {k: _py(np.asarray(v)[i]) for k, v in self.angles.items()}
        unseen = {k for k, v in self.inputs["observed"].items() if not bool(np.asarray(v)[i])}
        unseen |= {k for k, v in angles["measured"].items() if v is None}
        angles["not_observed"] = list(NOT_OBSERVED) + sorted(unseen)
        out["angles"] = angles
        return out


def _py(v):
    v = np.asarray(v).item()
    if isinstance(v, float):
        return round(v, 3) if np.isfinite(v) else None
    return v


def score_angles(angles: dict, context: ErgoContext | None = None, thresholds: AngleThresholds | None = None,
                 neutral_tol_deg: float = NEUTRAL_TOL_DEG) -> ScoredPoses:
    """REBA and RULA per side from :func:`measure_angles`-style angles (arrays (N,)); NaN angles were not seen:
    the scores are the worst case over them, with the best case beside (module docstring)."""
    worst = inputs_from_angles(angles, context, thresholds, case="worst")
    reba = {s: reba_arrays(worst[s]["reba"], neutral_tol_deg) for s in ("left", "right")}
    rula = {s: rula_arrays(worst[s]["rula"], neutral_tol_deg) for s in ("left", "right")}
    if all(bool(np.all(v)) for v in worst["observed"].values()):
        return ScoredPoses(angles, worst, reba, rula, reba, rula)  # every input seen: best = worst
    best = inputs_from_angles(angles, context, thresholds, case="best")
    reba_best = {s: reba_arrays(best[s]["reba"], neutral_tol_deg) for s in ("left", "right")}
    rula_best = {s: rula_arrays(best[s]["rula"], neutral_tol_deg) for s in ("left", "right")}
    return ScoredPoses(angles, worst, reba, rula, reba_best, rula_best)


def score_joints(joints_m, context: ErgoContext | None = None, thresholds: AngleThresholds | None = None,
                 neutral_tol_deg: float = NEUTRAL_TOL_DEG, up=(0.0, 0.0, 1.0)) -> ScoredPoses:
    """Measure angles on (N, 18, 3) joints (m, z up) and score REBA and RULA for every pose, vectorised."""
    j = np.asarray(joints_m, dtype=float)
    if j.ndim == 2:
        j = j[None]
    return score_angles(measure_angles(j, up), context, thresholds, neutral_tol_deg)
