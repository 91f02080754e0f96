"""Velodyne VLP-16 model, mounted sideways on a stepper motor: beam table, firing timing, ray directions.

The VLP-16 spins about its own z axis at ``spin_hz``; mounted sideways its 16 lines sweep vertical circles, and the
stepper turns the sensor about the world's vertical, so that half a stepper revolution covers every direction.
One *update* is half a stepper revolution of ``update_s`` seconds.

Frames: the scan frame is the robot's base frame (x forward, y left, z up, origin on the ground under the stepper
axis); the sensor's optical centre sits on the stepper axis at ``height_m``.

References
----------
Velodyne LiDAR, VLP-16 User Manual 63-9243 Rev. E (beam table, firing timing, packet format).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.errors import InputError

__all__ = [
    "FIRING_S",
    "SEQUENCE_S",
    "VLP16_ELEVATION_DEG",
    "VLP16_VERTICAL_OFFSET_M",
    "StudyTable1",
    "SweepRays",
    "Vlp16Mount",
    "beam_directions_sensor",
    "resolution_table",
]

# Firing order: laser id 0..15 (Velodyne manual, ROS driver calibration).
VLP16_ELEVATION_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=float)
VLP16_VERTICAL_OFFSET_M = np.array([11.2, -0.7, 9.7, -2.2, 8.1, -3.7, 6.6, -5.1, 5.1, -6.6, 3.7, -8.1, 2.2, -9.7,
                                    0.7, -11.2]) * 1e-3
FIRING_S = 2.304e-6          # one laser fires every 2.304 us
SEQUENCE_S = 55.296e-6       # a 16-laser firing sequence (16 firings + recharge)
MAX_RANGE_M = 100.0


def beam_directions_sensor(azimuth_rad, laser: np.ndarray) -> np.ndarray:
    """Unit ray directions (N, 3) in the sensor frame for azimuths (N,) and laser ids (N,).

    Velodyne convention: x = cos(w) cos(a), y = -cos(w) sin(a), z = sin(w) (azimuth clockwise seen from above).
    """
    w = np.radians(VLP16_ELEVATION_DEG)[laser]
    a = np.asarray(azimuth_rad, float)
    cw = np.cos(w)
    return np.stack([cw * np.cos(a), -cw * np.sin(a), np.sin(w)], axis=-1)


@dataclass(frozen=True)
class SweepRays:
    """Every firing of one update: origins and directions in the scan frame, time from update start, laser id."""

    origins_m: np.ndarray      # (N, 3)
    directions: np.ndarray     # (N, 3) unit
    t_s: np.ndarray            # (N,)
    laser: np.ndarray          # (N,) int, firing order id
    stepper_rad: np.ndarray    # (N,) stepper angle at the firing

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class Vlp16Mount:
    """A VLP-16 on its side, turned about the vertical by a stepper: half a revolution per update.

    Parameters
    ----------
    spin_hz : the VLP-16's own rotation rate (5 to 20 Hz; 20 Hz gives 0.4 deg between firings).
    update_s : time of one update (half a stepper revolution).
    height_m : height of the optical centre above the robot's base frame origin.
    """

    spin_hz: float = 20.0
    update_s: float = 2.4
    height_m: float = 1.0
    stepper_start_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (5.0 <= self.spin_hz <= 20.0):
            raise InputError(f"spin_hz: must be within [5, 20] Hz, got {self.spin_hz}")
        if not (self.update_s > 0 and np.isfinite(self.update_s)):
            raise InputError(f"update_s: must be > 0, got {self.update_s}")

    @property
    def azimuth_step_deg(self) -> float:
        """Sensor azimuth between firing sequences (the sideways mount's vertical resolution)."""
        return 360.0 * self.spin_hz * SEQUENCE_S

    @property
    def lines_per_update(self) -> float:
        """Vertical scan lines per update: 16 per sensor revolution."""
        return 16.0 * self.spin_hz * self.update_s

    @property
    def mean_horizontal_resolution_deg(self) -> float:
        """180 deg of stepper motion (a full 360 deg cloud) shared by the update's lines."""
        return 180.0 / self.lines_per_update

    @property
    def firings_per_update(self) -> int:
        return int(self.update_s / SEQUENCE_S) * 16

    def sensor_to_stepper(self) -> np.ndarray:
        """Rotation (3, 3) of the sideways mount: sensor z (spin axis) -> stepper x, sensor x -> down."""
        return np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])

    def stepper_rad(self, t_s) -> np.ndarray:
        """Stepper angle at times ``t_s`` (s from the first update's start): half a revolution per update."""
        return self.stepper_start_rad + np.pi * np.asarray(t_s, float) / self.update_s

    def sensor_to_scan(self, points_sensor, t_s) -> np.ndarray:
        """Returns (N, 3) in the sensor's own frame, fired at times ``t_s`` (N,), to the scan frame (N, 3)."""
        p = np.asarray(points_sensor, float)[:, :3] @ self.sensor_to_stepper().T
        a = self.stepper_rad(t_s)
        c, s = np.cos(a), np.sin(a)
        return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2] + self.height_m], -1)

    def scan_to_sensor(self, points_m, t_s) -> np.ndarray:
        """The inverse of :meth:`sensor_to_scan`."""
        p = np.asarray(points_m, float)[:, :3]
        a = self.stepper_rad(t_s)
        c, s = np.cos(a), np.sin(a)
        q = np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2] - self.height_m], -1)
        return q @ self.sensor_to_stepper()

    def rays(self, t0_s: float = 0.0, azimuth0_rad: float = 0.0) -> SweepRays:
        """All firings of one update starting at time ``t0_s`` (exact VLP-16 firing timing)."""
        n_seq = int(self.update_s / SEQUENCE_S)
        seq = np.arange(n_seq)
        laser = np.arange(16)
        t = (seq[:, None] * SEQUENCE_S + laser[None, :] * FIRING_S).ravel()
        lid = np.broadcast_to(laser, (n_seq, 16)).ravel()
        azimuth = azimuth0_rad + 2 * np.pi * self.spin_hz * t
        d_sensor = beam_directions_sensor(azimuth, lid)
        # The per-laser vertical offset is along the sensor's z axis (the spin axis).
        o_sensor = np.zeros_like(d_sensor)
        o_sensor[:, 2] = VLP16_VERTICAL_OFFSET_M[lid]
        m = self.sensor_to_stepper()
        stepper = self.stepper_start_rad + np.pi * (t0_s + t) / self.update_s
        c, s = np.cos(stepper), np.sin(stepper)
        d_m = d_sensor @ m.T
        o_m = o_sensor @ m.T
        d = np.stack([c * d_m[:, 0] - s * d_m[:, 1], s * d_m[:, 0] + c * d_m[:, 1], d_m[:, 2]], axis=-1)
        o = np.stack([c * o_m[:, 0] - s * o_m[:, 1], s * o_m[:, 0] + c * o_m[:, 1], o_m[:, 2] + self.height_m], -1)
        return SweepRays(o, d, t, lid, stepper)


@dataclass(frozen=True)
class StudyTable1:
    """The study's Table 1: update interval (s), vertical lines per update, mean horizontal resolution (deg)."""

    update_s: tuple = (1.2, 1.4, 2.1, 2.4, 2.5, 2.9)
    lines: tuple = (374, 447, 641, 720, 523, 927)
    horizontal_deg: tuple = (0.48, 0.40, 0.28, 0.25, 0.34, 0.19)


def resolution_table(spin_hz: float = 20.0, study: StudyTable1 | None = None) -> list[dict]:
    """Table 1 re-created from the scanner model, beside the study's figures.

    Lines per update are ``16 * spin_hz * update_s``; the mean horizontal resolution is 180 deg (half a stepper
    revolution gives a full cloud) over the lines; the vertical resolution is the sensor's azimuth step
    ``360 * spin_hz * 55.296 us``. ``implied_spin_hz`` is the rate the study's line count implies.
    """
    study = study or StudyTable1()
    rows = []
    for t, lines, hres in zip(study.update_s, study.lines, study.horizontal_deg, strict=True):
        m = Vlp16Mount(spin_hz=spin_hz, update_s=t)
        rows.append({
            "update_s": t,
            "lines_model": round(m.lines_per_update, 1),
            "lines_study": lines,
            "horizontal_deg_model": round(m.mean_horizontal_resolution_deg, 3),
            "horizontal_deg_study": hres,
            "horizontal_deg_from_study_lines": round(180.0 / lines, 3),
            "vertical_deg_model": round(m.azimuth_step_deg, 3),
            "implied_spin_hz": round(lines / (16 * t), 2),
            "firings_model": m.firings_per_update,
        })
    return rows
