"""The smooth-motion gate: drop a new estimate that jumps further than the machine could have moved."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["GateDecision", "SmoothMotionGate", "gate_step"]


@dataclass(frozen=True)
class GateDecision:
    accepted: bool
    value_m: np.ndarray          # the value to use: the new one, or the last accepted one
    jump_m: float
    reason: str = ""


def gate_step(previous_m, new_m, dt_s: float, max_speed_m_s: float = 1.5, min_jump_m: float = 0.3) -> GateDecision:
    """Accept ``new_m`` unless it lies more than ``max(min_jump_m, max_speed_m_s * dt_s)`` from ``previous_m``.

    ``previous_m`` None (no history) or a non-finite new value are handled: the first is accepted, the second
    rejected with a reason.
    """
    new = np.asarray(new_m, float)
    if not np.all(np.isfinite(new)):
        prev = None if previous_m is None else np.asarray(previous_m, float)
        return GateDecision(False, prev if prev is not None else new, float("nan"), "gate: new estimate not finite")
    if previous_m is None:
        return GateDecision(True, new, 0.0)
    prev = np.asarray(previous_m, float)
    jump = float(np.linalg.norm(new - prev))
    limit = max(min_jump_m, max_speed_m_s * max(float(dt_s), 0.0))
    if jump > limit:
        return GateDecision(False, prev, jump, f"gate: jump {jump:.2f} m exceeds {limit:.2f} m in {dt_s:.2f} s")
    return GateDecision(True, new, jump)


@dataclass
class SmoothMotionGate:
    """Per-track gate: keeps the last accepted value of each id; ``reset_after`` rejections in a row re-seed it."""

    max_speed_m_s: float = 1.5
    min_jump_m: float = 0.3
    reset_after: int = 3
    _last: dict = field(default_factory=dict)
    _rejects: dict = field(default_factory=dict)

    def __call__(self, track_id, value_m, t_s: float) -> GateDecision:
        prev = self._last.get(track_id)
        d = gate_step(None if prev is None else prev[0], value_m, 0.0 if prev is None else t_s - prev[1],
                      self.max_speed_m_s, self.min_jump_m)
        if d.accepted:
            self._last[track_id] = (d.value_m, t_s)
            self._rejects[track_id] = 0
            return d
        n = self._rejects.get(track_id, 0) + 1
        self._rejects[track_id] = n
        if n >= self.reset_after and np.all(np.isfinite(value_m)):
            # The machine really moved: accept the new position after repeated consistent rejections.
            self._last[track_id] = (np.asarray(value_m, float), t_s)
            self._rejects[track_id] = 0
            return GateDecision(True, np.asarray(value_m, float), d.jump_m, "gate: re-seeded after rejections")
        return d
