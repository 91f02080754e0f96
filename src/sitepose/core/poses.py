"""Plain-JSON form of the estimators' results (arrays to lists, non-finite floats to null).

Each estimator returns its own frozen result type (``markers.track.ArmState``, ``keypoints.predict.Detection``,
``lidar.workspace.WorkspaceUpdate``, ...); what they share is the failure protocol of ``docs/architecture.md``
and this conversion.
"""

from __future__ import annotations

import numpy as np

__all__ = ["jsonable"]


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
