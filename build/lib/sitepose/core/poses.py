"""What the estimators' results share: the failure protocol (:class:`Outcome`) and their plain-JSON form.

Each estimator returns its own frozen result type (``keypoints.kinematic_fit.KinematicFit``,
``lidar.excavator.ExcavatorEstimate``, ``lidar.workspace.WorkspaceUpdate``, ...): a common pose type would carry
either too little for one stage or fields that mean nothing to another. See ``docs/architecture.md``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Outcome", "jsonable"]


class Outcome:
    """The failure protocol of every result: ``reason`` is None on success, else one line saying why no estimate
    was made; ``bool(result)`` is ``reason is None``.

    A mixin for (frozen) dataclasses that declare ``reason: str | None = None``; it adds no field.
    """

    __slots__ = ()
    reason: str | None

    def __bool__(self) -> bool:
        return self.reason is None


def jsonable(value):
    """Plain-JSON form: arrays to lists, non-finite floats to None, recursively."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value
