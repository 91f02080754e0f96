"""RULA: Rapid Upper Limb Assessment, every rule of the original paper, scalar and vectorised.

Angles in degrees, extension is negative flexion; band rule (RULA: a boundary angle scores the band further from
neutral, the paper's "x or more") and neutral tolerance in :mod:`sitepose.ergonomics.tables`.

Choices where worksheets differ, all from the 1993 paper: Table A is the paper's (see
:data:`~sitepose.ergonomics.tables.RULA_TABLE_A`); muscle use is +1 when the posture is mainly static (held longer
than 1 min) or repeated more than 4 times a minute (one worksheet says 10 min); force/load follows
:func:`rula_force_load_score` (<2 kg intermittent 0; 2-10 kg intermittent 1; 2-10 kg static or repeated, or >10 kg
intermittent 2; >10 kg static or repeated, or shocks / rapid build-up 3; not "any >10 kg is 3"). The neck scores
0-10 flexion 1, 10-20 2, 20 or more 3, extension 4. The paper lists no trunk extension band: extension beyond the
neutral tolerance scores 2 here (a choice). Table C inputs are capped at 8 (wrist/arm) and 7 (neck/trunk/legs).

References
----------
McAtamney L., Corlett E.N. (1993), RULA: a survey method for the investigation of work-related upper limb
disorders, Applied Ergonomics 24(2):91-99.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from sitepose.ergonomics.sides import BothSides
from sitepose.ergonomics.tables import NEUTRAL_TOL_DEG, RULA_TABLE_A, RULA_TABLE_B, RULA_TABLE_C, band
from sitepose.errors import InputError

__all__ = ["RULA_ACTION", "RulaBoth", "RulaInputs", "RulaResult", "rula_arrays", "rula_force_load_score",
           "score_rula", "score_rula_both"]

RULA_ACTION = ((1, 2, 1, "acceptable"), (3, 4, 2, "investigate further"),
               (5, 6, 3, "investigate further and change soon"), (7, 7, 4, "investigate and change immediately"))
"""(lowest score, highest score, action level, meaning) of the paper's action levels."""


@dataclass(frozen=True)
class RulaInputs:
    """Inputs of one RULA assessment (one side). Degrees; ``wrist_twist`` 1 mid-range, 2 at or near the end of
    range; ``arm_force_load`` and ``trunk_force_load`` 0..3 (see :func:`rula_force_load_score`)."""

    upper_arm_flexion_deg: float = 0.0
    shoulder_raised: bool = False
    upper_arm_abducted: bool = False
    arm_supported_or_leaning: bool = False
    lower_arm_flexion_deg: float = 80.0
    lower_arm_across_midline_or_out: bool = False
    wrist_flexion_deg: float = 0.0
    wrist_deviated: bool = False
    wrist_twist: int = 1
    arm_muscle_use: bool = False
    arm_force_load: int = 0
    neck_flexion_deg: float = 0.0
    neck_twisted: bool = False
    neck_side_bent: bool = False
    trunk_flexion_deg: float = 0.0
    trunk_twisted: bool = False
    trunk_side_bent: bool = False
    legs_supported: bool = True
    trunk_muscle_use: bool = False
    trunk_force_load: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


FIELDS = tuple(f.name for f in fields(RulaInputs))
_BOOL = {f.name for f in fields(RulaInputs) if f.type in ("bool", bool)}


@dataclass(frozen=True)
class RulaResult:
    """A RULA grand score with every part score and table value."""

    score: int
    action_level: int
    action: str
    upper_arm: int
    lower_arm: int
    wrist: int
    wrist_twist: int
    table_a: int
    score_c: int
    neck: int
    trunk: int
    legs: int
    table_b: int
    score_d: int
    table_c: int

    def to_dict(self) -> dict:
        return asdict(self)


def rula_force_load_score(load_kg, static_or_repeated=False, shock_or_rapid=False) -> np.ndarray:
    """RULA force/load score (0..3) from the load and how it is held, by the 1993 paper's wording.

    <2 kg intermittent 0; 2-10 kg intermittent 1; 2-10 kg static or repeated 2; >10 kg intermittent 2;
    >10 kg static or repeated 3; shock or forces with a rapid build-up 3 (any load).
    """
    w = np.asarray(load_kg, dtype=float)
    if np.any(~np.isfinite(w) | (w < 0)):
        raise InputError("rula_force_load_score: load_kg must be finite and >= 0")
    rep = np.asarray(static_or_repeated, dtype=bool)
    base = np.where(w < 2.0, 0, np.where(w <= 10.0, np.where(rep, 2, 1), np.where(rep, 3, 2)))
    return np.where(np.asarray(shock_or_rapid, dtype=bool), 3, base)


def _arr(values: dict, name: str, shape) -> np.ndarray:
    a = np.asarray(values.get(name, getattr(RulaInputs, name)))
    if name in _BOOL:
        return np.broadcast_to(a.astype(bool), shape)
    a = np.broadcast_to(a.astype(float), shape)
    if not np.all(np.isfinite(a)):
        raise InputError(f"rula: {name} must be finite")
    return a


def _int_range(g, name, lo, hi):
    a = g[name]
    if np.any((a < lo) | (a > hi) | (a != np.round(a))):
        raise InputError(f"rula: {name} must be an integer {lo}..{hi}")
    return a.astype(np.int64)


def rula_arrays(values: dict, neutral_tol_deg: float = NEUTRAL_TOL_DEG) -> dict[str, np.ndarray]:
    """Score many RULA assessments at once from arrays named by the :class:`RulaInputs` fields.

    Returns a dict of int arrays: every :class:`RulaResult` field except ``action``.
    """
    unknown = set(values) - set(FIELDS)
    if unknown:
        raise InputError(f"rula: unknown inputs {sorted(unknown)}; expected {FIELDS}")
    shape = np.broadcast_shapes(*(np.shape(v) for v in values.values())) if values else ()
    g = {n: _arr(values, n, shape) for n in FIELDS}
    tol = float(neutral_tol_deg)
    twist = _int_range(g, "wrist_twist", 1, 2)
    arm_force = _int_range(g, "arm_force_load", 0, 3)
    trunk_force = _int_range(g, "trunk_force_load", 0, 3)

    # Upper arm: 20 ext to 20 flex 1; >20 ext or 20-45 flex 2; 45-90 3; >90 4; +1 raised, +1 abducted, -1 supported.
    f = g["upper_arm_flexion_deg"]
    upper = np.where(f >= 0, band(f, [20.0, 45.0, 90.0], upper=True) + 1, band(-f, [20.0]) + 1)
    upper = np.maximum(upper + g["shoulder_raised"] + g["upper_arm_abducted"] - g["arm_supported_or_leaning"], 1)
    # Lower arm: 60-100 1; 0-60 or >100 2; +1 working across the midline or out to the side.
    f = g["lower_arm_flexion_deg"]
    lower = np.where((f >= 60.0) & (f <= 100.0), 1, 2) + g["lower_arm_across_midline_or_out"]
    # Wrist: neutral 1; 0-15 up or down 2; >15 3; +1 deviated.
    w = np.abs(g["wrist_flexion_deg"])
    wrist = np.where(w <= tol, 1, band(w, [15.0], upper=True) + 2) + g["wrist_deviated"]
    table_a = RULA_TABLE_A[upper - 1, lower - 1, wrist - 1, twist - 1].astype(np.int64)
    score_c = table_a + g["arm_muscle_use"] + arm_force

    # Neck: 0-10 flexion 1; 10-20 2; >20 3; in extension 4; +1 twisted, +1 side-bent.
    f = g["neck_flexion_deg"]
    neck = np.where(f >= -tol, band(f, [10.0, 20.0], upper=True) + 1, 4) + g["neck_twisted"] + g["neck_side_bent"]
    # Trunk: upright / well supported 1; 0-20 2; 20-60 3; >60 4; +1 twisted, +1 side-bent.
    f = g["trunk_flexion_deg"]
    trunk = np.where(f <= tol, np.where(f >= -tol, 1, 2), band(f, [20.0, 60.0], upper=True) + 2)
    trunk = trunk + g["trunk_twisted"] + g["trunk_side_bent"]
    legs = np.where(g["legs_supported"], 1, 2)
    table_b = RULA_TABLE_B[neck - 1, trunk - 1, legs - 1].astype(np.int64)
    score_d = table_b + g["trunk_muscle_use"] + trunk_force

    table_c = RULA_TABLE_C[np.minimum(score_c, 8) - 1, np.minimum(score_d, 7) - 1].astype(np.int64)
    level = band(table_c, [2, 4, 6]) + 1
    return {"score": table_c, "action_level": level, "upper_arm": upper, "lower_arm": lower, "wrist": wrist,
            "wrist_twist": twist, "table_a": table_a, "score_c": score_c, "neck": neck, "trunk": trunk, "legs": legs,
            "table_b": table_b, "score_d": score_d, "table_c": table_c}


def _result(d: dict, i=()) -> RulaResult:
    vals = {k: int(np.asarray(v)[i]) for k, v in d.items()}
    return RulaResult(action=RULA_ACTION[vals["action_level"] - 1][3], **vals)


def score_rula(inputs: RulaInputs, neutral_tol_deg: float = NEUTRAL_TOL_DEG) -> RulaResult:
    """Score one RULA assessment (one side).

    References
    ----------
    McAtamney L., Corlett E.N. (1993), Applied Ergonomics 24(2):91-99.
    """
    if not isinstance(inputs, RulaInputs):
        raise InputError(f"score_rula: expected RulaInputs, got {type(inputs).__name__}")
    return _result(rula_arrays(inputs.to_dict(), neutral_tol_deg))


RulaBoth = BothSides  # RULA sides: BothSides[RulaResult]
"""RULA for the left and the right side (:class:`BothSides` of RulaResult)."""


def score_rula_both(left: RulaInputs, right: RulaInputs, neutral_tol_deg: float = NEUTRAL_TOL_DEG) -> RulaBoth:
    """Score both sides and keep both; the worse is reported."""
    return RulaBoth(score_rula(left, neutral_tol_deg), score_rula(right, neutral_tol_deg))
