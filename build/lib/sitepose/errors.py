"""The exceptions sitepose raises. The CLI turns each into one line on stderr and its ``exit_code``.

Exit codes (docs/cli.md): 0 done, 1 the environment failed (an output that cannot be written, a lock held by
another run, a killed worker), 2 bad input (a missing or malformed file, a value out of range, a bad option).
"""


class SiteposeError(Exception):
    """Base of every error sitepose raises on purpose."""

    exit_code = 2


class InputError(SiteposeError, ValueError):
    """Bad input: a file that cannot be read, a parameter outside its rule, a malformed config."""


class OutputError(SiteposeError, OSError):
    """An output that cannot be written: read-only, disk full, no permission, locked by another run (exit 1)."""

    exit_code = 1


class EstimationError(SiteposeError):
    """An estimate that cannot be made from otherwise valid input."""


class CalibrationError(SiteposeError):
    """A calibration that is missing, inconsistent or impossible."""


class ModelWeightsError(SiteposeError):
    """A model file that is missing, corrupt or of the wrong kind."""


def check_finite(name: str, value) -> None:
    """Raise InputError unless every element of ``value`` is finite."""
    import numpy as np

    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: must be finite, got {arr.tolist() if arr.size <= 8 else 'non-finite values'}")


def check_shape(name: str, value, shape: tuple) -> "object":
    """Return ``value`` as a float array, raising InputError unless it matches ``shape`` (-1 is any size)."""
    import numpy as np

    arr = np.asarray(value, dtype=float)
    ok = arr.ndim == len(shape) and all(s == -1 or s == a for s, a in zip(shape, arr.shape, strict=True))
    if not ok:
        want = "(" + ", ".join("N" if s == -1 else str(s) for s in shape) + ")"
        raise InputError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr
