"""REBA: Rapid Entire Body Assessment, every rule of the original worksheet, scalar and vectorised.

Angles in degrees, extension is negative flexion. The band rule and the neutral tolerance are described in
:mod:`sitepose.ergonomics.tables`. One :class:`RebaInputs` describes one side (the arm group is per side);
:func:`score_reba_both` scores left and right and reports the worse, as the paper allows.

References
----------
Hignett S., McAtamney L. (2000), Rapid Entire Body Assessment (REBA), Applied Ergonomics 31(2):201-205.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from sitepose.ergonomics.sides import BothSides
from sitepose.ergonomics.tables import NEUTRAL_TOL_DEG, REBA_TABLE_A, REBA_TABLE_B, REBA_TABLE_C, band
from sitepose.errors import InputError

__all__ = ["REBA_RISK", "RebaBoth", "RebaInputs", "RebaResult", "reba_arrays", "reba_risk", "score_reba",
           "score_reba_both"]

REBA_RISK = ((1, 1, 0, "negligible"), (2, 3, 1, "low"), (4, 7, 2, "medium"), (8, 10, 3, "high"),
             (11, 15, 4, "very high"))
"""(lowest score, highest score, action level, risk) of the paper's action levels."""


@dataclass(frozen=True)
class RebaInputs:
    """Inputs of one REBA assessment (one side). Degrees; flags are booleans; ``coupling`` 0 good .. 3 unacceptable.

    ``sitting`` (an extension of the issue's field list) removes the knee adjustment, as the paper says
    "not for sitting".
    """

    neck_flexion_deg: float = 0.0
    neck_twisted: bool = False
    neck_side_bent: bool = False
    trunk_flexion_deg: float = 0.0
    trunk_twisted: bool = False
    trunk_side_bent: bool = False
    legs_bilateral: bool = True
    knee_flexion_deg: float = 0.0
    upper_arm_flexion_deg: float = 0.0
    shoulder_raised: bool = False
    upper_arm_abducted: bool = False
    arm_supported_or_leaning: bool = False
    lower_arm_flexion_deg: float = 80.0
    wrist_flexion_deg: float = 0.0
    wrist_deviated_or_twisted: bool = False
    load_kg: float = 0.0
    shock_or_rapid_force: bool = False
    coupling: int = 0
    static_over_1min: bool = False
    repeated_small_range: bool = False
    rapid_large_change: bool = False
    sitting: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


FIELDS = tuple(f.name for f in fields(RebaInputs))
_BOOL = {f.name for f in fields(RebaInputs) if f.type in ("bool", bool)}


@dataclass(frozen=True)
class RebaResult:
    """A REBA score with every part score and table value."""

    score: int
    action_level: int
    risk: str
    trunk: int
    neck: int
    legs: int
    upper_arm: int
    lower_arm: int
    wrist: int
    table_a: int
    load_force: int
    score_a: int
    table_b: int
    coupling: int
    score_b: int
    table_c: int
    activity: int

    def to_dict(self) -> dict:
        return asdict(self)


def reba_risk(score) -> tuple[np.ndarray, np.ndarray]:
    """Action level (0..4) and risk index into :data:`REBA_RISK` for final scores (any shape)."""
    s = np.asarray(score)
    level = band(s, [1, 3, 7, 10])
    return level, level


def _arr(values: dict, name: str, n_shape) -> np.ndarray:
    v = values.get(name, getattr(RebaInputs, name))
    a = np.asarray(v)
    if name in _BOOL:
        return np.broadcast_to(a.astype(bool), n_shape)
    a = np.broadcast_to(a.astype(float), n_shape)
    if not np.all(np.isfinite(a)):
        raise InputError(f"reba: {name} must be finite")
    return a


def reba_arrays(values: dict, neutral_tol_deg: float = NEUTRAL_TOL_DEG) -> dict[str, np.ndarray]:
    """Score many REBA assessments at once from arrays named by the :class:`RebaInputs` fields.

    Parameters
    ----------
    values : mapping of field name to array-like (broadcast together; missing fields take the defaults).
    neutral_tol_deg : magnitude up to which trunk and neck angles count as upright / neutral.

    Returns
    -------
    dict of int arrays: every :class:`RebaResult` field except ``risk`` (``action_level`` gives it).
    """
    unknown = set(values) - set(FIELDS)
    if unknown:
        raise InputError(f"reba: unknown inputs {sorted(unknown)}; expected {FIELDS}")
    shape = np.broadcast_shapes(*(np.shape(v) for v in values.values())) if values else ()
    g = {n: _arr(values, n, shape) for n in FIELDS}
    tol = float(neutral_tol_deg)
    coupling = g["coupling"]
    if np.any((coupling < 0) | (coupling > 3) | (coupling != np.round(coupling))):
        raise InputError("reba: coupling must be an integer 0 (good) .. 3 (unacceptable)")
    if np.any(g["load_kg"] < 0):
        raise InputError("reba: load_kg must be >= 0")

    # Trunk: upright 1; 0-20 flexion or extension 2; 20-60 flexion or >20 extension 3; >60 flexion 4; +1 twisted
    # or side-bent (one point for either, so the trunk score is 1..5 as Table A).
    f = g["trunk_flexion_deg"]
    trunk = np.where(f >= 0, band(f, [tol, 20.0, 60.0]) + 1, band(-f, [tol, 20.0]) + 1)
    trunk = trunk + (g["trunk_twisted"] | g["trunk_side_bent"])  # one +1 for "twisting or side flexed"
    # Neck: 0-20 flexion 1; >20 flexion or in extension 2; +1 twisted or side-bent.
    f = g["neck_flexion_deg"]
    neck = np.where(f >= -tol, band(f, [20.0]) + 1, 2) + (g["neck_twisted"] | g["neck_side_bent"])
    # Legs: bilateral / walking / sitting 1, unilateral or unstable 2; +1 knee 30-60, +2 knee >60 (not sitting).
    k = g["knee_flexion_deg"]
    # "between 30 and 60" names 30 (so 30 deg adds 1); ">60" leaves 60 in the +1 band.
    knee = (k >= 30.0).astype(np.int64) + (k > 60.0)
    legs = np.where(g["legs_bilateral"], 1, 2) + np.where(g["sitting"], 0, knee)
    # Upper arm: 20 ext to 20 flex 1; >20 ext or 20-45 flex 2; 45-90 3; >90 4; +1 abducted, +1 raised, -1 supported.
    f = g["upper_arm_flexion_deg"]
    upper = np.where(f >= 0, band(f, [20.0, 45.0, 90.0]) + 1, band(-f, [20.0]) + 1)
    upper = np.maximum(upper + g["upper_arm_abducted"] + g["shoulder_raised"] - g["arm_supported_or_leaning"], 1)
    # Lower arm: 60-100 flexion 1; <60 or >100 2.
    f = g["lower_arm_flexion_deg"]
    lower = np.where((f >= 60.0) & (f <= 100.0), 1, 2)
    # Wrist: 0-15 flexion/extension 1; >15 2; +1 deviated or twisted.
    wrist = band(np.abs(g["wrist_flexion_deg"]), [15.0]) + 1 + g["wrist_deviated_or_twisted"]

    table_a = REBA_TABLE_A[trunk - 1, neck - 1, legs - 1].astype(np.int64)
    # Load/force: <5 kg 0; 5-10 kg 1; >10 kg 2; +1 shock or rapid build-up of force.
    w = g["load_kg"]
    load = (w >= 5.0).astype(np.int64) + (w > 10.0) + g["shock_or_rapid_force"]
    score_a = table_a + load
    table_b = REBA_TABLE_B[upper - 1, lower - 1, wrist - 1].astype(np.int64)
    coup = coupling.astype(np.int64)
    score_b = table_b + coup
    table_c = REBA_TABLE_C[score_a - 1, score_b - 1].astype(np.int64)
    activity = (g["static_over_1min"].astype(np.int64) + g["repeated_small_range"] + g["rapid_large_change"])
    score = table_c + activity
    level, _ = reba_risk(score)
    return {"score": score, "action_level": level, "trunk": trunk, "neck": neck, "legs": legs, "upper_arm": upper,
            "lower_arm": lower, "wrist": wrist, "table_a": table_a, "load_force": load, "score_a": score_a,
            "table_b": table_b, "coupling": coup, "score_b": score_b, "table_c": table_c, "activity": activity}


def _result(d: dict, i=()) -> RebaResult:
    vals = {k: int(np.asarray(v)[i]) for k, v in d.items()}
    return RebaResult(risk=REBA_RISK[vals["action_level"]][3], **vals)


def score_reba(inputs: RebaInputs, neutral_tol_deg: float = NEUTRAL_TOL_DEG) -> RebaResult:
    """Score one REBA assessment (one side).

    References
    ----------
    Hignett S., McAtamney L. (2000), Applied Ergonomics 31(2):201-205.
    """
    if not isinstance(inputs, RebaInputs):
        raise InputError(f"score_reba: expected RebaInputs, got {type(inputs).__name__}")
    return _result(reba_arrays(inputs.to_dict(), neutral_tol_deg))


RebaBoth = BothSides  # REBA sides: BothSides[RebaResult]
"""REBA for the left and the right side (:class:`BothSides` of RebaResult)."""


def score_reba_both(left: RebaInputs, right: RebaInputs, neutral_tol_deg: float = NEUTRAL_TOL_DEG) -> RebaBoth:
    """Score both sides and keep both; the paper scores each side and takes the higher forward."""
    return RebaBoth(score_reba(left, neutral_tol_deg), score_reba(right, neutral_tol_deg))
