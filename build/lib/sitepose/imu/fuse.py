"""Fusion of the four IMUs into joint angles: a complementary filter per link (gyro integration corrected by the
accelerometer's tilt and the magnetometer's tilt-compensated heading), then forward kinematics to the bucket.

References
----------
Mahony R., Hamel T., Pflimlin J.-M. (2008), Nonlinear complementary filters on the special orthogonal group,
IEEE Trans. Automatic Control 53(5) (the complementary idea, here per angle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.core.kinematics import MachineGeometry, forward_kinematics, relative_from_absolute
from sitepose.imu.simulate import ImuData

__all__ = ["FusedAngles", "fuse_imus"]


@dataclass(frozen=True)
class FusedAngles:
    """Joint angles (N, 4) rad (swing relative to ``yaw_rad``), bucket-tip path (N, 3) m in the machine frame."""

    q_rad: np.ndarray
    tip_m: np.ndarray
    heading_rad: np.ndarray
    inclination_rad: np.ndarray


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def fuse_imus(data: ImuData, geometry: MachineGeometry, *, tau_tilt_s: float = 1.0, tau_heading_s: float = 20.0,
              yaw_rad: float = 0.0, initial_q_rad=None) -> FusedAngles:
    """Complementary filters: inclination of boom, stick, bucket and heading of the house.

    For a link frame Rz(h) Ry(-i): accelerometer tilt i = atan2(f_x, f_z); rates di/dt = -w_y and
    dh/dt = w_x sin i + w_z cos i; magnetometer heading from the field with the pitch undone. During a dropout the
    estimate is held. ``tau_*`` are the crossover time constants (s).
    """
    t = data.t_s
    n = len(t)
    dt = float(np.median(np.diff(t)))
    a_tilt = tau_tilt_s / (tau_tilt_s + dt)
    a_head = tau_heading_s / (tau_heading_s + dt)
    incl = np.zeros((4, n))
    head = np.zeros(n)
    q0 = None if initial_q_rad is None else np.asarray(initial_q_rad, float)
    for k in range(4):
        f, w, m, ok = data.accel_m_s2[k], data.gyro_rad_s[k], data.mag[k], data.valid[k]
        tilt_acc = np.arctan2(f[:, 0], f[:, 2]) if k > 0 else np.zeros(n)
        est = tilt_acc[np.argmax(ok)] if q0 is None or k == 0 else np.cumsum(q0[1:])[k - 1]
        for i in range(n):
            if ok[i]:
                est = a_tilt * (est - w[i, 1] * dt) + (1 - a_tilt) * tilt_acc[i] if k > 0 else 0.0
            incl[k, i] = est
    # Heading from the house IMU (level): gyro z integrated, pulled towards the magnetometer heading.
    f, w, m, ok = data.accel_m_s2[0], data.gyro_rad_s[0], data.mag[0], data.valid[0]
    mag_head = np.arctan2(-m[:, 1], m[:, 0])
    est = mag_head[np.argmax(ok)] if q0 is None else yaw_rad + q0[0]
    for i in range(n):
        if ok[i]:
            pred = est + w[i, 2] * dt
            est = pred + (1 - a_head) * _wrap(mag_head[i] - pred)
        head[i] = est
    q = np.column_stack([_wrap(head - yaw_rad), relative_from_absolute(incl[1:].T)])
    tip = forward_kinematics(geometry, q)[:, 3]
    return FusedAngles(q, tip, head, incl[1:].T)
