"""Four simulated IMUs on an excavator (house, boom, stick, bucket): gyroscope, accelerometer and magnetometer
with noise, bias, magnetic disturbance near steel and dropouts, driven by an exact joint-angle trajectory.

Each link frame is ``Rz(heading) @ Ry(-inclination)`` (x along the link, z up when level); the house has zero
inclination. Sensor readings are in the link frame: gyro = body angular rate + bias (random walk) + white noise;
accelerometer = specific force R^T (a + g e_z) at the sensor (motion acceleration by differentiating its path);
magnetometer = R^T (earth field + disturbance), the disturbance a body-fixed residual hard-iron offset plus a
slowly varying world-frame field (Ornstein-Uhlenbeck), which turns into heading drift.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import numpy as np

from sitepose.core.kinematics import MachineGeometry, absolute_from_relative, forward_kinematics
from sitepose.errors import InputError

__all__ = ["GRAVITY_M_S2", "ImuData", "ImuNoise", "link_rotations", "simulate_imus", "waypoint_trajectory"]

GRAVITY_M_S2 = 9.80665
LINKS = ("house", "boom", "stick", "bucket")


@dataclass(frozen=True)
class ImuNoise:
    """Sensor error model (MEMS class). Densities per sqrt(Hz); the field in units of its horizontal part."""

    gyro_noise_deg_s: float = 0.05           # white noise per sample at 50 Hz (0.007 deg/s/sqrt(Hz))
    gyro_bias_deg_s: float = 0.05            # residual bias after a standstill calibration (1 sigma)
    gyro_bias_walk_deg_s2: float = 0.002     # bias random walk per sqrt(s)
    accel_noise_m_s2: float = 0.02
    accel_bias_m_s2: float = 0.02
    mag_noise: float = 0.01
    mag_hard_iron: float = 0.03              # residual body-fixed offset
    mag_disturbance: float = 0.1             # steel nearby: world-frame field, 1 sigma
    mag_disturbance_tau_s: float = 60.0
    dropout_rate_hz: float = 0.02            # bursts per second per IMU
    dropout_s: float = 1.0                   # burst length

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ImuData:
    """Readings of the four IMUs: ``gyro_rad_s``, ``accel_m_s2``, ``mag`` (4, N, 3), ``valid`` (4, N), ``t_s`` (N,)."""

    t_s: np.ndarray
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray
    mag: np.ndarray
    valid: np.ndarray


def waypoint_trajectory(q_points_rad, move_s: float = 3.0, dwell_s: float = 1.0, rate_hz: float = 50.0,
                        repeats: int = 1):
    """Joint angles (N, 4) visiting ``q_points_rad`` (M, 4) in order, ``repeats`` times, with smooth (cosine)
    moves and a dwell at each point. Returns (t_s (N,), q (N, 4), index (M * repeats,) of each dwell's middle)."""
    pts = np.asarray(q_points_rad, float)
    if pts.ndim != 2 or pts.shape[1] != 4 or len(pts) < 1:
        raise InputError(f"q_points_rad: expected shape (M, 4), got {pts.shape}")
    seq = np.concatenate([pts] * repeats)
    n_move, n_dwell = max(int(move_s * rate_hz), 1), max(int(dwell_s * rate_hz), 1)
    qs, marks = [np.repeat(seq[:1], n_dwell, 0)], [n_dwell // 2]
    for a, b in itertools.pairwise(seq):
        s = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n_move, endpoint=False))
        qs.append(a + (b - a) * s[:, None])
        qs.append(np.repeat(b[None], n_dwell, 0))
        marks.append(sum(len(x) for x in qs) - n_dwell // 2 - 1)
    q = np.concatenate(qs)
    return np.arange(len(q)) / rate_hz, q, np.array(marks)


def link_rotations(q_rad, yaw_rad: float = 0.0) -> np.ndarray:
    """World-from-link rotations (4, N, 3, 3) of house, boom, stick and bucket for joint angles (N, 4)."""
    q = np.asarray(q_rad, float)
    heading = yaw_rad + q[:, 0]
    incl = np.concatenate([np.zeros((len(q), 1)), absolute_from_relative(q)], 1)   # (N, 4)
    ch, sh = np.cos(heading), np.sin(heading)
    out = np.zeros((4, len(q), 3, 3))
    for k in range(4):
        c, s = np.cos(incl[:, k]), np.sin(incl[:, k])
        # Rz(h) @ Ry(-incl)
        out[k, :, 0] = np.stack([ch * c, -sh, -ch * s], -1)
        out[k, :, 1] = np.stack([sh * c, ch, -sh * s], -1)
        out[k, :, 2] = np.stack([s, np.zeros_like(s), c], -1)
    return out


def _ou(n: int, dt: float, sigma: float, tau: float, rng) -> np.ndarray:
    a = np.exp(-dt / tau)
    out = np.zeros((n, 3))
    out[0] = rng.normal(0, sigma, 3)
    w = rng.normal(0, sigma * np.sqrt(1 - a * a), (n, 3))
    for i in range(1, n):
        out[i] = a * out[i - 1] + w[i]
    return out


def simulate_imus(t_s, q_rad, geometry: MachineGeometry, noise: ImuNoise | None = None, rng=None, *,
                  yaw_rad: float = 0.0, dip_deg: float = 60.0) -> ImuData:
    """Readings of IMUs on the house (on the swing axis, 1.5 m up) and at the middle of each arm link."""
    noise = noise or ImuNoise()
    rng = np.random.default_rng(rng)
    t = np.asarray(t_s, float)
    q = np.asarray(q_rad, float)
    if q.shape != (len(t), 4) or len(t) < 3:
        raise InputError(f"q_rad: expected shape ({len(t)}, 4) matching t_s, got {q.shape}")
    dt = float(np.median(np.diff(t)))
    n = len(t)
    rot = link_rotations(q, yaw_rad)
    kp = forward_kinematics(geometry, q)                                       # (N, 4, 3) machine frame
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    kp = kp @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
    pos = np.stack([np.broadcast_to([0.0, 0.0, 1.5], (n, 3)), (kp[:, 0] + kp[:, 1]) / 2,
                    (kp[:, 1] + kp[:, 2]) / 2, (kp[:, 2] + kp[:, 3]) / 2])  # (4, N, 3)
    acc_world = np.gradient(np.gradient(pos, dt, axis=1), dt, axis=1)
    # Body angular rate from consecutive rotations: log(R_i^T R_{i+1}) / dt.
    rel = np.einsum("knji,knjl->knil", rot[:, :-1], rot[:, 1:])
    ang = np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(ang > 1e-12, ang / (2 * np.sin(ang)), 0.5)
    vee = np.stack([rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0],
                    rel[..., 1, 0] - rel[..., 0, 1]], -1) * f[..., None]
    omega = np.concatenate([vee, vee[:, -1:]], 1) / dt                          # (4, N, 3)
    g = np.array([0.0, 0.0, GRAVITY_M_S2])
    spec_world = acc_world + g
    accel = np.einsum("knji,knj->kni", rot, spec_world)
    dip = np.radians(dip_deg)
    earth = np.array([np.cos(dip), 0.0, -np.sin(dip)]) / np.cos(dip)            # horizontal part = 1
    gyro = np.empty_like(omega)
    mag = np.empty_like(omega)
    acc_out = np.empty_like(accel)
    valid = np.ones((4, n), bool)
    d2r = np.pi / 180
    for k in range(4):
        bias = rng.normal(0, noise.gyro_bias_deg_s * d2r, 3) + np.cumsum(
            rng.normal(0, noise.gyro_bias_walk_deg_s2 * d2r * np.sqrt(dt), (n, 3)), 0)
        gyro[k] = omega[k] + bias + rng.normal(0, noise.gyro_noise_deg_s * d2r, (n, 3))
        acc_out[k] = accel[k] + rng.normal(0, noise.accel_bias_m_s2, 3) + rng.normal(0, noise.accel_noise_m_s2, (n, 3))
        disturb = _ou(n, dt, noise.mag_disturbance, noise.mag_disturbance_tau_s, rng)
        disturb[:, 2] = 0.0
        field = earth + disturb
        mag[k] = (np.einsum("nji,nj->ni", rot[k], field) + rng.normal(0, noise.mag_hard_iron, 3)
                  + rng.normal(0, noise.mag_noise, (n, 3)))
        n_drop = rng.poisson(noise.dropout_rate_hz * t[-1])
        for start in rng.uniform(0, t[-1], n_drop):
            valid[k, (t >= start) & (t < start + noise.dropout_s)] = False
    return ImuData(t, gyro, acc_out, mag, valid)
