"""Joint angles from 18 3D joints by projection on the body's planes, and the REBA/RULA inputs they give.

Body planes (hand-written: no library defines them for this skeleton):

* pelvis frame: ``u0`` the world vertical, ``l0`` the hip line (right to left hip) made horizontal, ``f0 = l0 x u0``
  (forward). Its sagittal plane has normal ``l0``, frontal ``f0``, horizontal ``u0``.
* trunk frame: ``ut`` pelvis -> thorax, ``lt`` the shoulder line made perpendicular to ``ut``, ``ft = lt x ut``.

Each angle follows the study's Eq. 1-3: a segment vector S = J_b - J_a (Eq. 1) is projected on a body plane of
normal P, S - (S.P / |P|^2) P (Eq. 2), and the angle to a reference axis is the arccos of the normalised dot
product (Eq. 3), signed by the forward component (extension negative). Side bend and abduction are the angle between
a segment and the sagittal plane (defined for any flexion, unlike a frontal projection of an arm raised overhead);
trunk twist is the angle between shoulder line and hip line in the trunk's transverse plane; a raised shoulder is
the elevation of thorax -> shoulder above that plane (thorax is the shoulder midpoint, so only a tilt of the shoulder
line is visible: one side up is the other down); elbow, wrist and knee flexion are the 3D angle between segments.

What 18 joints cannot show is taken from :class:`ErgoContext` and listed in ``not_observed``: neck twist (nose is
the head-thorax midpoint, so the face direction is unknown), wrist deviation and twist, signed wrist extension
(the magnitude is measured), load, force, coupling, muscle use, activity, arm support and sitting.

References
----------
Kim W. et al. (2023), CP3D construction-pose dataset and ergonomic analysis (Eq. 1-3, body planes).
Hignett & McAtamney (2000); McAtamney & Corlett (1993) for the definitions being measured.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sitepose.core.skeleton import JOINTS
from sitepose.ergonomics.reba import FIELDS as REBA_FIELDS
from sitepose.ergonomics.rula import FIELDS as RULA_FIELDS
from sitepose.ergonomics.rula import rula_force_load_score
from sitepose.errors import InputError

__all__ = ["ANGLE_KEYS", "NOT_OBSERVED", "UNSEEN_CASES", "UNSEEN_FILL", "AngleThresholds", "ErgoContext",
           "inputs_from_angles", "measure_angles"]

_J = {n: i for i, n in enumerate(JOINTS)}
SIDES = ("left", "right")
_PRE = {"left": "l_", "right": "r_"}
SIDE_KEYS = ("upper_arm_flexion_deg", "upper_arm_abduction_deg", "shoulder_elevation_deg", "lower_arm_flexion_deg",
             "wrist_flexion_deg", "knee_flexion_deg", "wrist_across_m", "wrist_out_m")
BODY_KEYS = ("trunk_flexion_deg", "trunk_side_bend_deg", "trunk_twist_deg", "neck_flexion_deg",
             "neck_side_bend_deg", "shoulder_width_m", "ankle_height_diff_m", "knee_above_ankle_m")
ANGLE_KEYS = BODY_KEYS + tuple(f"{p}{k}" for p in ("l_", "r_") for k in SIDE_KEYS)

NOT_OBSERVED = ("neck_twisted", "wrist_deviated_or_twisted", "wrist_deviated", "wrist_twist", "load_kg",
                "shock_or_rapid_force", "coupling", "static_over_1min", "repeated_small_range", "rapid_large_change",
                "arm_supported_or_leaning", "arm_muscle_use", "arm_force_load", "trunk_muscle_use",
                "trunk_force_load", "sitting")
"""Inputs no skeleton shows: they come from :class:`ErgoContext` (user inputs or defaults)."""


@dataclass(frozen=True)
class AngleThresholds:
    """Angles (deg) and distances beyond which a flag is set; choices, since the papers draw them without numbers."""

    side_bend_deg: float = 10.0
    twist_deg: float = 10.0
    shoulder_raised_deg: float = 10.0
    abducted_deg: float = 20.0
    out_to_side_frac: float = 0.5     # wrist outside the shoulder by this fraction of the shoulder width
    unilateral_ankle_m: float = 0.10  # one ankle this much above the other: one leg bears the weight
    kneeling_m: float = 0.15          # a knee this close to the lowest ankle height: kneeling (unstable base)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ErgoContext:
    """The inputs a skeleton cannot show, given by the user (defaults: none of them present).

    ``arm_force_load`` / ``trunk_force_load`` None: derived from ``load_kg`` by RULA's force rule; muscle use None:
    derived as RULA defines it (static over 1 min or repeated over 4 times a minute).
    """

    load_kg: float = 0.0
    shock_or_rapid_force: bool = False
    coupling: int = 0
    static_over_1min: bool = False
    repeated_small_range: bool = False
    rapid_large_change: bool = False
    sitting: bool = False
    arm_supported_or_leaning: bool = False
    neck_twisted: bool = False
    wrist_deviated: bool = False
    wrist_twist: int = 1
    arm_muscle_use: bool | None = None
    trunk_muscle_use: bool | None = None
    arm_force_load: int | None = None
    trunk_force_load: int | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.load_kg) and self.load_kg >= 0):
            raise InputError(f"load_kg: must be finite and >= 0, got {self.load_kg}")
        if self.coupling not in (0, 1, 2, 3):
            raise InputError(f"coupling: must be 0 (good) .. 3 (unacceptable), got {self.coupling}")
        if self.wrist_twist not in (1, 2):
            raise InputError(f"wrist_twist: must be 1 (mid-range) or 2 (end of range), got {self.wrist_twist}")
        for name in ("arm_force_load", "trunk_force_load"):
            v = getattr(self, name)
            if v is not None and v not in (0, 1, 2, 3):
                raise InputError(f"{name}: must be 0..3, got {v}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "context") -> ErgoContext:
        known = set(cls.__dataclass_fields__)
        bad = set(d) - known
        if bad:
            raise InputError(f"{source}: unknown keys {sorted(bad)}; expected some of {sorted(known)}")
        try:
            return cls(**d)
        except TypeError as exc:
            raise InputError(f"{source}: {exc}") from None


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _project(s, p):
    """Eq. (2): S projected on the plane of unit normal P."""
    return s - _dot(s, p)[..., None] * p


def _angle_deg(a, b):
    """Eq. (3): arccos of the normalised dot product, degrees."""
    with np.errstate(invalid="ignore", divide="ignore"):
        c = _dot(a, b) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _signed_in_plane(s, normal, ref, forward):
    """Angle (deg) of S projected on the plane of ``normal`` from ``ref``, negative where it points backward."""
    sp = _project(s, normal)  # Eq. (2)
    ang = _angle_deg(sp, ref)  # Eq. (3)
    return np.where(_dot(sp, forward) < 0, -ang, ang)


def _arm_flexion_deg(s, normal, down, forward):
    """Upper-arm flexion in (-90, 270): behind the body counts as extension only below the shoulder's horizontal,
    so an arm raised overhead and slightly back stays flexed (> 180) instead of flipping to extension."""
    sp = _project(s, normal)  # Eq. (2)
    ang = _angle_deg(sp, down)  # Eq. (3)
    back = _dot(sp, forward) < 0
    return np.where(back, np.where(_dot(sp, down) >= 0, -ang, 360.0 - ang), ang)


def _out_of_plane_deg(s, normal):
    with np.errstate(invalid="ignore", divide="ignore"):
        c = _dot(s, normal) / np.linalg.norm(s, axis=-1)
    return np.degrees(np.arcsin(np.clip(c, -1.0, 1.0)))


def measure_angles(joints_m, up=(0.0, 0.0, 1.0)) -> dict[str, np.ndarray]:
    """Every angle a skeleton shows, from 18 joints.

    Parameters
    ----------
    joints_m : (..., 18, 3) joints in metres, in :data:`sitepose.core.skeleton.JOINTS` order, world frame.
    up : the world's vertical (default z up).

    Returns
    -------
    dict of arrays (...,) keyed by :data:`ANGLE_KEYS` (degrees and metres); NaN where a joint is missing.
    """
    j = np.asarray(joints_m, dtype=float)
    if j.ndim < 2 or j.shape[-2:] != (18, 3):
        raise InputError(f"joints_m: expected shape (..., 18, 3), got {j.shape}")
    J = {n: j[..., i, :] for n, i in _J.items()}
    u0 = np.broadcast_to(_unit(np.asarray(up, dtype=float)), j.shape[:-2] + (3,))
    l0 = _unit(_project(J["l_hip"] - J["r_hip"], u0))
    f0 = np.cross(l0, u0)
    trunk = J["thorax"] - J["pelvis"]  # Eq. (1)
    ut = _unit(trunk)
    shoulders = J["l_shoulder"] - J["r_shoulder"]
    lt = _unit(_project(shoulders, ut))
    ft = np.cross(lt, ut)
    out = {
        "trunk_flexion_deg": _signed_in_plane(trunk, l0, u0, f0),
        "trunk_side_bend_deg": _out_of_plane_deg(trunk, l0),
    }
    hips_t = _project(J["l_hip"] - J["r_hip"], ut)
    out["trunk_twist_deg"] = np.degrees(np.arctan2(_dot(np.cross(hips_t, lt), ut), _dot(hips_t, lt)))
    neck = J["head"] - J["thorax"]
    out["neck_flexion_deg"] = _signed_in_plane(neck, lt, ut, ft)
    out["neck_side_bend_deg"] = _out_of_plane_deg(neck, lt)
    width = np.linalg.norm(shoulders, axis=-1)
    out["shoulder_width_m"] = width
    az = _dot(J["l_ankle"], u0), _dot(J["r_ankle"], u0)
    out["ankle_height_diff_m"] = np.abs(az[0] - az[1])
    lowest = np.minimum(*az)
    out["knee_above_ankle_m"] = np.minimum(_dot(J["l_knee"], u0), _dot(J["r_knee"], u0)) - lowest
    for side in SIDES:
        p = _PRE[side]
        outward = lt if side == "left" else -lt
        arm = J[p + "elbow"] - J[p + "shoulder"]
        fore = J[p + "wrist"] - J[p + "elbow"]
        hand = J[p + "hand"] - J[p + "wrist"]
        out[p + "upper_arm_flexion_deg"] = _arm_flexion_deg(arm, lt, -ut, ft)
        out[p + "upper_arm_abduction_deg"] = _out_of_plane_deg(arm, outward)
        out[p + "shoulder_elevation_deg"] = _out_of_plane_deg(J[p + "shoulder"] - J["thorax"], ut)
        out[p + "lower_arm_flexion_deg"] = _angle_deg(arm, fore)
        out[p + "wrist_flexion_deg"] = _angle_deg(fore, hand)
        out[p + "knee_flexion_deg"] = _angle_deg(J[p + "knee"] - J[p + "hip"], J[p + "ankle"] - J[p + "knee"])
        out[p + "wrist_across_m"] = -_dot(J[p + "wrist"] - J["thorax"], outward)
        out[p + "wrist_out_m"] = _dot(J[p + "wrist"] - J[p + "shoulder"], outward)
    return out


UNSEEN_CASES = ("best", "worst")
"""How an input that was not observed is filled: ``best`` the value with the lowest part score (the neutral posture),
``worst`` the value with the highest (see :data:`UNSEEN_FILL`)."""

UNSEEN_FILL = {
    # measured quantity: (best-case value, worst-case value); every part score rises monotonically with these
    # choices and the published tables never decrease along any input (tested), so filling every unseen input with
    # its best (worst) value gives the lowest (highest) final score over all values the unseen inputs could take.
    "trunk_flexion_deg": (0.0, 90.0),        # upright 1 .. >60 flexion 4 (REBA and RULA)
    "trunk_twist_deg": (0.0, np.inf), "trunk_side_bend_deg": (0.0, np.inf),
    "neck_flexion_deg": (0.0, -30.0),        # 0 flexion 1 .. extension (REBA 2, RULA 4, the highest of both)
    "neck_side_bend_deg": (0.0, np.inf),
    "ankle_height_diff_m": (0.0, np.inf), "knee_above_ankle_m": (1.0, 0.0),  # bilateral .. unilateral / kneeling
    "upper_arm_flexion_deg": (0.0, 120.0),   # 1 .. >90 flexion 4
    "upper_arm_abduction_deg": (0.0, 90.0), "shoulder_elevation_deg": (0.0, 90.0),
    "lower_arm_flexion_deg": (80.0, 30.0),   # 60-100 1 .. <60 2
    "wrist_flexion_deg": (0.0, 30.0),        # REBA 1 .. 2, RULA 1 .. 3
    "knee_flexion_deg": (0.0, 90.0),         # +0 .. +2
    "wrist_across_m": (-1.0, 1.0), "wrist_out_m": (0.0, np.inf),
}


def inputs_from_angles(angles: dict, context: ErgoContext | None = None,
                       thresholds: AngleThresholds | None = None, case: str = "best") -> dict[str, dict]:
    """REBA and RULA inputs per side from measured angles and the user's context.

    Parameters
    ----------
    case : ``"best"`` or ``"worst"``: how a measured input that is NaN (a joint not seen) is filled, from
        :data:`UNSEEN_FILL`. ``best`` is the neutral posture.

    Returns
    -------
    {"left": {"reba": {field: array}, "rula": {field: array}}, "right": {...},
     "observed": {field: bool array}}; an input is observed where every angle it needs is finite.
    """
    if case not in UNSEEN_CASES:
        raise InputError(f"case: expected one of {UNSEEN_CASES}, got {case!r}")
    k = UNSEEN_CASES.index(case)
    ctx = context or ErgoContext()
    th = thresholds or AngleThresholds()
    a = {k: np.asarray(v, dtype=float) for k, v in angles.items()}
    shape = np.broadcast_shapes(*(v.shape for v in a.values()))
    observed: dict[str, np.ndarray] = {}

    def take(name, key):
        value = a[key]
        base = key[2:] if key[:2] in ("l_", "r_") else key
        v = np.broadcast_to(value, shape)
        ok = np.isfinite(v)
        observed[name] = observed[name] & ok if name in observed else ok
        return np.where(ok, v, UNSEEN_FILL[base][k])

    trunk_flex = take("trunk_flexion_deg", "trunk_flexion_deg")
    trunk_twisted = np.abs(take("trunk_twisted", "trunk_twist_deg")) > th.twist_deg
    trunk_side = np.abs(take("trunk_side_bent", "trunk_side_bend_deg")) > th.side_bend_deg
    neck_flex = take("neck_flexion_deg", "neck_flexion_deg")
    neck_side = np.abs(take("neck_side_bent", "neck_side_bend_deg")) > th.side_bend_deg
    unilateral = (take("legs_bilateral", "ankle_height_diff_m") > th.unilateral_ankle_m) | (
        take("legs_bilateral", "knee_above_ankle_m") < th.kneeling_m)
    static_or_rep = ctx.static_over_1min or ctx.repeated_small_range
    muscle_arm = static_or_rep if ctx.arm_muscle_use is None else ctx.arm_muscle_use
    muscle_trunk = static_or_rep if ctx.trunk_muscle_use is None else ctx.trunk_muscle_use
    force = int(rula_force_load_score(ctx.load_kg, static_or_rep, ctx.shock_or_rapid_force))
    arm_force = force if ctx.arm_force_load is None else ctx.arm_force_load
    trunk_force = force if ctx.trunk_force_load is None else ctx.trunk_force_load
    out: dict[str, dict] = {}
    for side in SIDES:
        p = _PRE[side]
        ua = take(p + "upper_arm_flexion_deg", p + "upper_arm_flexion_deg")
        abd = take(p + "upper_arm_abducted", p + "upper_arm_abduction_deg") > th.abducted_deg
        raised = take(p + "shoulder_raised", p + "shoulder_elevation_deg") > th.shoulder_raised_deg
        la = take(p + "lower_arm_flexion_deg", p + "lower_arm_flexion_deg")
        wr = take(p + "wrist_flexion_deg", p + "wrist_flexion_deg")
        kn = take(p + "knee_flexion_deg", p + "knee_flexion_deg")
        across = take(p + "lower_arm_across_midline_or_out", p + "wrist_across_m") > 0
        width = np.broadcast_to(a["shoulder_width_m"], shape)
        wo = take(p + "lower_arm_across_midline_or_out", p + "wrist_out_m")
        # the wrist is out to the side when beyond a fraction of the shoulder width (unseen width: the fill decides)
        out_side = np.where(np.isfinite(width), (wo > th.out_to_side_frac * width) & (width > 0), wo > 0.5)
        common = {"trunk_flexion_deg": trunk_flex, "trunk_twisted": trunk_twisted, "trunk_side_bent": trunk_side,
                  "neck_flexion_deg": neck_flex, "neck_twisted": np.full(shape, ctx.neck_twisted),
                  "neck_side_bent": neck_side, "upper_arm_flexion_deg": ua, "shoulder_raised": raised,
                  "upper_arm_abducted": abd, "arm_supported_or_leaning": np.full(shape, ctx.arm_supported_or_leaning),
                  "lower_arm_flexion_deg": la, "wrist_flexion_deg": wr}
        reba = {**common, "legs_bilateral": ~unilateral, "knee_flexion_deg": kn,
                "wrist_deviated_or_twisted": np.full(shape, ctx.wrist_deviated or ctx.wrist_twist == 2),
                "load_kg": np.full(shape, float(ctx.load_kg)), "shock_or_rapid_force": ctx.shock_or_rapid_force,
                "coupling": ctx.coupling, "static_over_1min": ctx.static_over_1min,
                "repeated_small_range": ctx.repeated_small_range, "rapid_large_change": ctx.rapid_large_change,
                "sitting": ctx.sitting}
        rula = {**common, "lower_arm_across_midline_or_out": across | out_side, "wrist_deviated": ctx.wrist_deviated,
                "wrist_twist": ctx.wrist_twist, "arm_muscle_use": muscle_arm, "arm_force_load": arm_force,
                "legs_supported": ~unilateral, "trunk_muscle_use": muscle_trunk, "trunk_force_load": trunk_force}
        out[side] = {"reba": {k: reba[k] for k in REBA_FIELDS}, "rula": {k: rula[k] for k in RULA_FIELDS}}
    out["observed"] = observed
    return out
