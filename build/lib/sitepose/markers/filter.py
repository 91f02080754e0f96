"""Constant-velocity Kalman filter for one link angle: measurement first, with dropout handling and gating.

Written by hand (a 2-state filter is a few lines; filterpy and friends add nothing here). The state is
(angle rad, rate rad/s), the process noise a white acceleration of ``accel_sigma`` (rad/s^2). The gate weighs the
measurement's own quality against the prediction: the innovation is compared with
``max(gate_sigma * sqrt(P + r), gate_min)``, ``r`` the measurement's own variance. A measurement outside the gate
that is *precise* (the caller says so: both tags of the pair, strong decodes, small spread and reprojection) is
never replaced by the prediction: the filter re-acquires at it (``reacquired``; the motion model was wrong, as
after dropped frames or in a time-lapse). A weak one outside the gate is an ``outlier``, unless it agrees with the
previous rejected measurement (two in a row that agree: re-acquire at once) or ``reset_after`` were rejected in a
row. With no accepted measurement for ``max_gap_s`` the link is lost and the next measurement starts afresh.

References
----------
Bar-Shalom Y., Li X.R., Kirubarajan T. (2001), Estimation with Applications to Tracking and Navigation, sec. 6.3.2
(discrete white-noise acceleration model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.errors import InputError

__all__ = ["PRECISE_GATE_SIGMA", "AngleFilter", "FilterStep"]

# A precise measurement farther than this many standard deviations of the innovation from the prediction
# re-acquires (no floor: its own sigma says how far it may be); within it, it is folded in as usual.
PRECISE_GATE_SIGMA = 3.0


@dataclass(frozen=True)
class FilterStep:
    """One step: the estimate (rad; None when lost), its rate (rad/s) and std (rad), and what happened.

    ``status``: ``measured`` (measurement accepted), ``predicted`` (no measurement, within the gap),
    ``outlier`` (a weak measurement rejected; the estimate is the prediction), ``reacquired`` (re-started at a
    precise measurement, or at two consecutive ones that agree), ``reset`` (re-started after ``reset_after``
    rejections), ``lost`` (no estimate).
    """

    angle_rad: float | None
    rate_rad_s: float | None
    sigma_rad: float | None
    status: str


class AngleFilter:
    """Constant-velocity Kalman filter of one angle; ``enabled=False`` passes measurements through."""

    def __init__(self, accel_sigma_rad_s2: float = np.radians(30), gate_sigma: float = 5.0,
                 gate_min_rad: float = np.radians(4), max_gap_s: float = 0.5, reset_after: int = 3,
                 enabled: bool = True) -> None:
        if not (accel_sigma_rad_s2 > 0 and gate_sigma > 0 and gate_min_rad >= 0 and max_gap_s >= 0):
            raise InputError("AngleFilter: accel_sigma and gate_sigma must be > 0, gate_min and max_gap >= 0")
        self.q = float(accel_sigma_rad_s2) ** 2
        self.gate_sigma, self.gate_min = float(gate_sigma), float(gate_min_rad)
        self.max_gap_s, self.reset_after, self.enabled = float(max_gap_s), int(reset_after), bool(enabled)
        self.x: np.ndarray | None = None
        self.P = np.eye(2)
        self.t_last: float | None = None
        self.t_meas: float | None = None
        self.rejected = 0
        self._last_rejected: tuple[float, float, float] | None = None  # (t_s, z, r) of the last rejected

    def _start(self, t_s: float, z: float, r: float) -> FilterStep:
        self.x = np.array([z, 0.0])
        self.P = np.diag([r, np.radians(30.0) ** 2])
        self.t_last = self.t_meas = t_s
        self.rejected = 0
        self._last_rejected = None
        return FilterStep(z, 0.0, float(np.sqrt(r)), "measured")

    def _restart(self, t_s: float, z: float, r: float, status: str) -> FilterStep:
        step = self._start(t_s, z, r)
        return FilterStep(step.angle_rad, step.rate_rad_s, step.sigma_rad, status)

    def step(self, t_s: float, z_rad: float | None, sigma_rad: float, precise: bool = False) -> FilterStep:
        """Advance to ``t_s`` and fold in measurement ``z_rad`` (None: not measured) of std ``sigma_rad``.

        ``precise``: the measurement's own quality is high enough that no prediction may overrule it.
        """
        r = float(sigma_rad) ** 2
        if not self.enabled:
            return FilterStep(z_rad, None, None if z_rad is None else float(sigma_rad),
                              "measured" if z_rad is not None else "lost")
        if self.x is None or self.t_meas is None or t_s - self.t_meas > self.max_gap_s:
            if z_rad is None:
                self.x = None
                return FilterStep(None, None, None, "lost")
            return self._start(t_s, z_rad, r)
        dt = max(t_s - self.t_last, 0.0)
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self.q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q
        self.t_last = t_s
        if z_rad is None:
            return FilterStep(float(self.x[0]), float(self.x[1]), float(np.sqrt(self.P[0, 0])), "predicted")
        innov = float(np.angle(np.exp(1j * (z_rad - self.x[0]))))
        S = self.P[0, 0] + r
        if precise and abs(innov) > PRECISE_GATE_SIGMA * np.sqrt(S):
            # A precise measurement that the motion model did not expect: the model is wrong, not the tags.
            return self._restart(t_s, z_rad, r, "reacquired")
        if abs(innov) > max(self.gate_sigma * np.sqrt(S), self.gate_min):
            prev = self._last_rejected
            if prev is not None and self.t_last is not None:
                # The previous frame's measurement was rejected too: if the two agree, the prediction is wrong.
                dz = abs(float(np.angle(np.exp(1j * (z_rad - prev[1])))))
                if dz <= max(self.gate_sigma * np.sqrt(r + prev[2]), self.gate_min):
                    return self._restart(t_s, z_rad, r, "reacquired")
            self.rejected += 1
            self._last_rejected = (t_s, float(z_rad), r)
            if self.rejected >= self.reset_after:
                return self._restart(t_s, z_rad, r, "reset")
            return FilterStep(float(self.x[0]), float(self.x[1]), float(np.sqrt(self.P[0, 0])), "outlier")
        self.rejected = 0
        self._last_rejected = None
        K = self.P[:, 0] / S
        self.x = self.x + K * innov
        self.P = self.P - np.outer(K, self.P[0, :])
        self.t_meas = t_s
        return FilterStep(float(self.x[0]), float(self.x[1]), float(np.sqrt(self.P[0, 0])), "measured")
