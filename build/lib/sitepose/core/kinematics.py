"""The shared excavator model: geometry, forward and inverse kinematics, Jacobian, error propagation.

Machine frame (ROS-like): origin on the swing axis at ground level, x along the boom at zero swing, z up.
Joint vector ``q = (swing, boom, stick, bucket)`` in radians. ``boom`` is the inclination of the boom-foot to
boom-stick pin line above the horizontal; ``stick`` is the stick relative to the boom and ``bucket`` the bucket
relative to the stick (both negative when folded down). Absolute inclinations are ``boom``, ``boom + stick`` and
``boom + stick + bucket``; markers, IMUs and LiDAR measure those, and :func:`relative_from_absolute` converts.

References
----------
Lundeen K.M., Dong S., Fredricks N., Akula M., Seo J., Kamat V.R. (2016), Optical marker-based end effector pose
estimation for articulated excavators, Automation in Construction 65:51-64 (link angles, kinematic equivalency).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sitepose.core.body import MachineBody
from sitepose.errors import EstimationError, InputError

__all__ = [
    "JOINT_NAMES",
    "KEYPOINT_NAMES",
    "JointAngles",
    "JointLimits",
    "MachineGeometry",
    "TipError",
    "absolute_from_relative",
    "forward_kinematics",
    "inverse_kinematics",
    "jacobian",
    "jacobian_all",
    "pin_inclination_rad",
    "relative_from_absolute",
    "tip_error",
]

JOINT_NAMES = ("swing", "boom", "stick", "bucket")
KEYPOINT_NAMES = ("boom_foot", "boom_stick", "stick_bucket", "bucket_tip")
_POINT_INDEX = {name: i for i, name in enumerate(KEYPOINT_NAMES)}


@dataclass(frozen=True)
class JointLimits:
    """Lower and upper bounds (rad) for ``(swing, boom, stick, bucket)``."""

    lower_rad: tuple[float, float, float, float] = (-np.pi, -np.pi / 2, -np.pi, -np.pi)
    upper_rad: tuple[float, float, float, float] = (np.pi, np.pi / 2, 0.0, np.pi / 4)

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower_rad, float), np.asarray(self.upper_rad, float)
        if lo.shape != (4,) or hi.shape != (4,) or np.any(lo > hi):
            raise InputError(f"limits: need 4 lower <= upper bounds, got {lo.tolist()} and {hi.tolist()}")

    def contains(self, q, tol_rad: float = 1e-9) -> np.ndarray:
        """True where every joint of ``q`` (..., 4) lies within the limits."""
        q = np.asarray(q, dtype=float)
        return np.all((q >= np.asarray(self.lower_rad) - tol_rad) & (q <= np.asarray(self.upper_rad) + tol_rad), -1)

    def clip(self, q) -> np.ndarray:
        return np.clip(np.asarray(q, float), self.lower_rad, self.upper_rad)

    def sample(self, n: int, rng=None) -> np.ndarray:
        """``n`` joint vectors drawn uniformly within the limits, shape (n, 4)."""
        rng = np.random.default_rng(rng)
        return rng.uniform(self.lower_rad, self.upper_rad, size=(n, 4))


@dataclass(frozen=True)
class MachineGeometry:
    """Link lengths (pin to pin, pin to tip), boom-foot position and marker-line offsets of one machine.

    ``*_marker_offset_rad`` is the kinematic-equivalency offset: the pin-to-pin line's inclination minus the
    inclination of the line through that link's markers (10.56 deg on the boom of the marker study's backhoe).
    ``body`` holds the body's dimensions (:class:`sitepose.core.body.MachineBody`), from which renderers, the
    LiDAR fit and the safety checks derive their shapes.
    """

    name: str
    boom_m: float
    stick_m: float
    bucket_m: float
    boom_foot_x_m: float = 0.0
    boom_foot_z_m: float = 0.0
    boom_marker_offset_rad: float = 0.0
    stick_marker_offset_rad: float = 0.0
    bucket_marker_offset_rad: float = 0.0
    limits: JointLimits = field(default_factory=JointLimits)
    body: MachineBody = field(default_factory=MachineBody, compare=False)

    def __post_init__(self) -> None:
        for key in ("boom_m", "stick_m", "bucket_m"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{key}: must be > 0, got {v}")

    @property
    def lengths_m(self) -> np.ndarray:
        return np.array([self.boom_m, self.stick_m, self.bucket_m])

    @property
    def marker_offsets_rad(self) -> np.ndarray:
        return np.array([self.boom_marker_offset_rad, self.stick_marker_offset_rad, self.bucket_marker_offset_rad])


@dataclass(frozen=True)
class JointAngles:
    """One joint configuration in radians; ``from_deg``/``as_deg`` convert at the edges."""

    swing_rad: float = 0.0
    boom_rad: float = 0.0
    stick_rad: float = 0.0
    bucket_rad: float = 0.0

    @classmethod
    def from_array(cls, q) -> JointAngles:
        q = np.asarray(q, dtype=float).reshape(4)
        return cls(*map(float, q))

    @classmethod
    def from_deg(cls, swing: float = 0.0, boom: float = 0.0, stick: float = 0.0, bucket: float = 0.0) -> JointAngles:
        return cls(*map(float, np.radians([swing, boom, stick, bucket])))

    def as_array(self) -> np.ndarray:
        return np.array([self.swing_rad, self.boom_rad, self.stick_rad, self.bucket_rad])

    def as_deg(self) -> dict[str, float]:
        return {f"{n}_deg": float(np.degrees(v)) for n, v in zip(JOINT_NAMES, self.as_array(), strict=True)}


def _as_q(q) -> np.ndarray:
    if isinstance(q, JointAngles):
        return q.as_array()
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise InputError(f"q: expected shape (..., 4) for (swing, boom, stick, bucket), got {q.shape}")
    return q


def absolute_from_relative(q) -> np.ndarray:
    """Absolute inclinations (..., 3) of boom, stick and bucket above the horizontal from ``q`` (..., 4)."""
    q = _as_q(q)
    return np.cumsum(q[..., 1:], axis=-1)


def relative_from_absolute(inclinations_rad) -> np.ndarray:
    """Relative joint angles (..., 3) ``(boom, stick, bucket)`` from absolute inclinations (..., 3)."""
    a = np.asarray(inclinations_rad, dtype=float)
    return np.concatenate([a[..., :1], np.diff(a, axis=-1)], axis=-1)


def pin_inclination_rad(marker_inclination_rad, offset_rad):
    """Pin-to-pin inclination from the inclination of the line through a link's markers (kinematic equivalency)."""
    return np.asarray(marker_inclination_rad, dtype=float) + offset_rad


def _planar(geometry: MachineGeometry, q: np.ndarray) -> np.ndarray:
    """Keypoints in the arm plane as (radial, height), shape (..., 4, 2)."""
    abs_rad = absolute_from_relative(q)
    steps = geometry.lengths_m[:, None] * np.stack([np.cos(abs_rad), np.sin(abs_rad)], axis=-1)
    foot = np.broadcast_to(np.array([geometry.boom_foot_x_m, geometry.boom_foot_z_m]), q.shape[:-1] + (2,))
    return np.concatenate([foot[..., None, :], foot[..., None, :] + np.cumsum(steps, axis=-2)], axis=-2)


def forward_kinematics(geometry: MachineGeometry, q) -> np.ndarray:
    """Keypoints ``boom_foot, boom_stick, stick_bucket, bucket_tip`` in the machine frame, shape (..., 4, 3), m."""
    q = _as_q(q)
    rz = _planar(geometry, q)
    c, s = np.cos(q[..., 0])[..., None], np.sin(q[..., 0])[..., None]
    return np.stack([rz[..., 0] * c, rz[..., 0] * s, rz[..., 1]], axis=-1)


def jacobian(geometry: MachineGeometry, q, point: str = "bucket_tip") -> np.ndarray:
    """d(point)/dq, shape (..., 3, 4), in m/rad, for ``q`` (..., 4) relative joint angles."""
    return jacobian_all(geometry, q)[..., _POINT_INDEX[point], :, :]


def jacobian_all(geometry: MachineGeometry, q) -> np.ndarray:
    """d(keypoints)/dq for all four keypoints, shape (..., 4, 3, 4), in m/rad."""
    q = _as_q(q)
    rz = _planar(geometry, q)
    r, z = rz[..., 0], rz[..., 1]                                          # (..., 4)
    c, s = np.cos(q[..., 0])[..., None], np.sin(q[..., 0])[..., None]
    jac = np.zeros(q.shape[:-1] + (4, 3, 4))
    jac[..., 0, 0], jac[..., 1, 0] = -r * s, r * c
    # Joint j (boom=1, stick=2, bucket=3) rotates every point beyond pin j-1 about that pin, in the arm plane.
    for j in range(1, 4):
        dr = -(z[..., j:] - z[..., j - 1, None])
        dz = r[..., j:] - r[..., j - 1, None]
        jac[..., j:, 0, j], jac[..., j:, 1, j], jac[..., j:, 2, j] = dr * c, dr * s, dz
    return jac


def inverse_kinematics(geometry: MachineGeometry, tip_m, bucket_inclination_rad: float) -> np.ndarray:
    """Joint angles (4,) that put the bucket tip at ``tip_m`` (machine frame) at the given absolute bucket inclination.

    Of the two elbow branches (and the two swing solutions, facing and backing the tip) the first within the joint
    limits is returned: facing before backing, the elbow-up branch (stick < 0) first. The bucket inclination is
    read in the arm plane of the solution. Raises EstimationError when the point is out of
    reach or no branch fits the limits.
    """
    tip = np.asarray(tip_m, dtype=float).reshape(3)
    if not np.all(np.isfinite(tip)) or not np.isfinite(bucket_inclination_rad):
        raise InputError(f"inverse_kinematics: tip_m and bucket inclination must be finite, got {tip.tolist()}")
    l1, l2, l3 = geometry.lengths_m
    radial = np.hypot(tip[0], tip[1])
    candidates = []
    # Facing the tip, or backing it (swing + pi: the tip lies behind the swing axis, as with a folded arm).
    # The bucket inclination is read in the arm plane of each solution.
    incl = bucket_inclination_rad
    for swing, r_tip in ((np.arctan2(tip[1], tip[0]), radial), (np.arctan2(-tip[1], -tip[0]), -radial)):
        wr = r_tip - l3 * np.cos(incl) - geometry.boom_foot_x_m
        wz = tip[2] - l3 * np.sin(incl) - geometry.boom_foot_z_m
        d2 = wr * wr + wz * wz
        cos_stick = (d2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        if abs(cos_stick) > 1 + 1e-12:
            continue
        for sign in (-1.0, 1.0):
            stick = sign * np.arccos(np.clip(cos_stick, -1, 1))
            boom = np.arctan2(wz, wr) - np.arctan2(l2 * np.sin(stick), l1 + l2 * np.cos(stick))
            boom = (boom + np.pi) % (2 * np.pi) - np.pi
            bucket = incl - boom - stick
            bucket = (bucket + np.pi) % (2 * np.pi) - np.pi
            candidates.append(np.array([swing, boom, stick, bucket]))
    if not candidates:
        raise EstimationError(f"inverse_kinematics: tip {tip.round(3).tolist()} m is out of reach of {geometry.name}")
    for q in candidates:
        if geometry.limits.contains(q, tol_rad=1e-7):
            return q
    raise EstimationError(
        f"inverse_kinematics: tip {tip.round(3).tolist()} m is reachable only outside the joint limits of "
        f"{geometry.name}"
    )


@dataclass(frozen=True)
class TipError:
    """Position uncertainty of one keypoint from joint-angle uncertainty.

    ``rms_*_m`` is the root of the covariance trace (expected 3D error); ``simple_rule_m`` is the marker study's
    shortcut, boom length times boom angle error, which ignores the stick's own error and the arm's reach.
    """

    point: str
    angles: str
    rms_first_order_m: float
    rms_monte_carlo_m: float | None
    cov_first_order_m2: np.ndarray
    cov_monte_carlo_m2: np.ndarray | None
    simple_rule_m: float

    def to_dict(self) -> dict:
        return {
            "point": self.point,
            "angles": self.angles,
            "rms_first_order_m": self.rms_first_order_m,
            "rms_monte_carlo_m": self.rms_monte_carlo_m,
            "simple_rule_m": self.simple_rule_m,
        }


def tip_error(
    geometry: MachineGeometry,
    q,
    sigma_rad,
    *,
    point: str = "stick_bucket",
    angles: str = "absolute",
    n_samples: int = 20000,
    rng=None,
) -> TipError:
    """Propagate joint-angle standard deviations to the position of ``point``, first order and by Monte Carlo.

    Parameters
    ----------
    q : (4,) joint angles (rad), relative as everywhere in this module.
    sigma_rad : (4,) or (3,) standard deviations; (3,) means (boom, stick, bucket) with no swing error.
    angles : ``"absolute"`` when each link's inclination is measured on its own (markers, IMUs, LiDAR: errors
        independent per absolute inclination), ``"relative"`` when each joint is measured on its own (encoders).
    n_samples : Monte Carlo draws; 0 skips Monte Carlo.
    """
    if point not in _POINT_INDEX:
        raise InputError(f"point: must be one of {KEYPOINT_NAMES}, got {point!r}")
    if angles not in ("absolute", "relative"):
        raise InputError(f"angles: must be 'absolute' or 'relative', got {angles!r}")
    q = _as_q(q).reshape(4)
    sigma = np.asarray(sigma_rad, dtype=float).reshape(-1)
    if sigma.shape == (3,):
        sigma = np.concatenate([[0.0], sigma])
    if sigma.shape != (4,) or np.any(sigma < 0) or not np.all(np.isfinite(sigma)):
        raise InputError(f"sigma_rad: expected 3 or 4 finite values >= 0, got {np.asarray(sigma_rad).tolist()}")
    # Relative angles are a linear map of absolute ones: q_rel = M @ (swing, a_boom, a_stick, a_bucket).
    to_rel = np.eye(4)
    if angles == "absolute":
        to_rel[2, 1] = to_rel[3, 2] = -1.0
    jac = jacobian(geometry, q, point) @ to_rel
    cov = jac @ np.diag(sigma**2) @ jac.T
    cov_mc = rms_mc = None
    if n_samples > 0:
        gen = np.random.default_rng(rng)
        noise = gen.standard_normal((n_samples, 4)) * sigma
        samples = forward_kinematics(geometry, q + noise @ to_rel.T)[:, _POINT_INDEX[point]]
        dev = samples - forward_kinematics(geometry, q)[_POINT_INDEX[point]]
        cov_mc = dev.T @ dev / n_samples
        rms_mc = float(np.sqrt(np.trace(cov_mc)))
    return TipError(point, angles, float(np.sqrt(np.trace(cov))), rms_mc, cov, cov_mc,
                    float(geometry.boom_m * sigma[1]))
