"""Voxel downsampling and ground segmentation: a RANSAC plane, and a non-flat method for slopes.

All functions are pure, on (N, 3) float arrays in metres, scan frame (z up).

References
----------
Fischler M.A., Bolles R.C. (1981), Random sample consensus, Comm. ACM 24(6):381-395.
Zhang K., Chen S.-C., Whitman D., Shyu M.-L., Yan J., Zhang C. (2003), A progressive morphological filter for
removing nonground measurements from airborne LIDAR data, IEEE TGRS 41(4):872-882 (the grey opening used below).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from sitepose.errors import InputError

__all__ = ["GroundModel", "Voxels", "finite_rows", "ground_nonflat", "ground_ransac", "plane_fit",
           "validate_points",
           "voxel_downsample"]


def validate_points(points, name: str = "points") -> np.ndarray:
    """(N, 3) float64 view of ``points`` (extra columns dropped); raises InputError for a bad shape."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 3:
        raise InputError(f"{name}: expected shape (N, 3) or (N, >=3), got {p.shape}")
    return np.ascontiguousarray(p[:, :3], dtype=np.float64)


@dataclass(frozen=True)
class Voxels:
    """Voxel centroids (M, 3), points per voxel (M,), and each input point's voxel index (N,)."""

    points_m: np.ndarray
    counts: np.ndarray
    inverse: np.ndarray
    voxel_m: float


def finite_rows(points_m: np.ndarray) -> np.ndarray:
    """Mask (N,) of rows whose three coordinates are finite.

    Through the rows' sums (one BLAS product: 3x faster than three column tests, 10x faster than ``.all(1)``): a
    NaN or an infinity makes the sum non-finite; so do coordinates summing past 1.8e308 m, which no sensor gives.
    """
    p = np.asarray(points_m, float)
    with np.errstate(over="ignore", invalid="ignore"):
        return np.isfinite(p @ np.ones(p.shape[1]))


# Largest dense table (cells) the voxel grouping uses before it falls back to sorting.
_MAX_DENSE_CELLS = 1 << 24


def _group(key: np.ndarray, size: int, arange: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group ids (N,) 0..M-1 of integer keys in [0, size) and one point index per group (M,), without sorting.

    Each point writes its index into a dense table at its key (the last write wins), so every point reads back
    one representative of its key; representatives are then numbered in point order. Only the N touched cells of
    the (uninitialised) table are written or read, so the cost is O(N) whatever ``size`` is.
    """
    n = len(key)
    table = np.empty(size, np.int32)
    table[key] = arange
    rep = table[key]
    first = np.zeros(n, bool)
    first[rep] = True
    reps = np.flatnonzero(first)
    rank = np.empty(n, np.int32)
    rank[reps] = np.arange(len(reps), dtype=np.int32)
    return rank[rep], reps


def voxel_downsample(points_m, voxel_m: float = 0.1, *, finite: bool = True) -> Voxels:
    """Mean of the points in each occupied voxel of edge ``voxel_m`` (voxels on the grid aligned to 0).

    Grouping is sort-free (O(N)): the occupied (x, y) columns are numbered through a dense table of the columns'
    bounding box, then the (column, z) cells through a second one (see ``_group``); very large extents fall back to
    ``np.unique`` on a packed int64 key. Voxels are numbered in order of their (x, y, z) cell. Non-finite points are
    dropped first when ``finite`` (their ``inverse`` is -1).
    """
    p = validate_points(points_m)
    if not (voxel_m > 0):
        raise InputError(f"voxel_m: must be > 0, got {voxel_m}")
    ok = finite_rows(p) if finite else None
    q = p[ok] if ok is not None and not ok.all() else p
    inverse = np.full(len(p), -1, np.int64)
    if len(q) == 0:
        return Voxels(np.zeros((0, 3)), np.zeros(0, np.int64), inverse, voxel_m)
    inv_v = 1.0 / voxel_m
    cells, span = [], []
    for i in range(3):                     # column-wise: reductions over axis 0 of an (N, 3) array are slow
        s = q[:, i] * inv_v
        s -= np.floor(s.min())
        c = s.astype(np.int64 if s.max() >= 2**31 - 1 else np.int32)
        cells.append(c)
        span.append(int(c.max()) + 1)
    n = len(q)
    if span[0] * span[1] <= _MAX_DENSE_CELLS and n < 2**31:
        arange = np.arange(n, dtype=np.int32)
        column, cols = _group(cells[0] * np.int32(span[1]) + cells[1], span[0] * span[1], arange)
        if len(cols) * span[2] <= _MAX_DENSE_CELLS:
            inv, reps = _group(column * np.int32(span[2]) + cells[2], len(cols) * span[2], arange)
            # Number the voxels in the order of their packed (x, y, z) key, as np.unique would (sorting the M
            # voxels, not the N points): the output does not depend on the points' order.
            vkey = (cells[0][reps].astype(np.int64) * span[1] + cells[1][reps]) * span[2] + cells[2][reps]
            m = len(reps)
            bits = max(int(m - 1).bit_length(), 1)
            if (span[0] * span[1] * span[2]).bit_length() + bits <= 62:
                # Sort (key, index) packed into one int64: np.sort is several times faster than np.argsort.
                order = np.sort((vkey << bits) | np.arange(m, dtype=np.int64)) & ((1 << bits) - 1)
            else:
                order = np.argsort(vkey)
            rank = np.empty(m, np.int32)
            rank[order] = np.arange(m, dtype=np.int32)
            inv = rank[inv]
        else:
            _, inv = np.unique(column.astype(np.int64) * span[2] + cells[2], return_inverse=True)
            m = int(inv.max()) + 1
    elif (span[0] * span[1] * span[2]).bit_length() < 63:
        key = (cells[0].astype(np.int64) * span[1] + cells[1]) * span[2] + cells[2]
        _, inv = np.unique(key, return_inverse=True)
        m = int(inv.max()) + 1
    else:                                  # a key would overflow int64 (absurd extents): unique rows
        _, inv = np.unique(np.stack(cells, 1), axis=0, return_inverse=True)
        m = int(inv.max()) + 1
    inv = inv.ravel()
    counts = np.bincount(inv, minlength=m)
    centers = np.empty((m, 3))
    for i in range(3):
        centers[:, i] = np.bincount(inv, q[:, i], m) / counts
    if ok is None:
        inverse[:] = inv
    else:
        inverse[ok] = inv
    return Voxels(centers, counts, inverse, voxel_m)


def plane_fit(points_m: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (normal with z >= 0, offset) of points (N, 3): the smallest eigenvector of the 3x3
    scatter matrix (column-wise means and one BLAS product, much faster than an SVD of the N x 3 matrix)."""
    c = np.array([points_m[:, 0].mean(), points_m[:, 1].mean(), points_m[:, 2].mean()])
    d = points_m - c
    _, v = np.linalg.eigh(d.T @ d)
    normal = v[:, 0] * np.sign(v[2, 0] + 1e-12)
    return normal, float(normal @ c)


@dataclass(frozen=True)
class GroundModel:
    """Ground found in a cloud: the plane ``normal . x = offset_m`` (normal up), inlier mask, height function.

    ``heights_m`` holds each point's height above the ground surface (plane or local surface). A ground that could
    not be found is falsy and carries ``reason``.
    """

    normal: np.ndarray
    offset_m: float
    inliers: np.ndarray
    heights_m: np.ndarray
    method: str
    reason: str = ""
    grid: dict | None = None

    def __bool__(self) -> bool:
        return not self.reason

    def height_of(self, points_m) -> np.ndarray:
        """Height (N,) of points above the ground: the local surface for the non-flat method, else the plane."""
        p = np.atleast_2d(np.asarray(points_m, float))
        if self.grid is not None:
            g = self.grid
            ij = np.floor((p[:, :2] - g["origin"]) / g["cell_m"]).astype(int)
            ij = np.clip(ij, 0, np.array(g["z"].shape) - 1)
            return p[:, 2] - g["z"][ij[:, 0], ij[:, 1]]
        return p @ self.normal - self.offset_m

    def to_dict(self) -> dict:
        return {"normal": self.normal.tolist() if np.all(np.isfinite(self.normal)) else None,
                "offset_m": float(self.offset_m) if np.isfinite(self.offset_m) else None,
                "method": self.method, "inliers": int(self.inliers.sum()), "reason": self.reason or None}


def _no_ground(n: int, method: str, reason: str) -> GroundModel:
    return GroundModel(np.full(3, np.nan), np.nan, np.zeros(n, bool), np.full(n, np.nan), method, reason)


def ground_ransac(points_m, *, threshold_m: float = 0.12, iterations: int = 200, max_tilt_deg: float = 25.0,
                  min_inliers: int = 50, sample_size: int = 4000, refine_size: int = 20000,
                  rng=None) -> GroundModel:
    """Dominant near-horizontal plane by RANSAC, refined by least squares on its inliers.

    Hypotheses are drawn all at once and scored on a random subsample of ``sample_size`` points (vectorised);
    planes tilted more than ``max_tilt_deg`` from horizontal are rejected; the refinement uses the inliers among
    ``refine_size`` random points (so a raw 324,000-point update costs about as much as its voxels). Normal up.
    """
    p = validate_points(points_m)
    n = len(p)
    if n < 3:
        return _no_ground(n, "ransac", f"ground: need at least 3 points, got {n}")
    rng = np.random.default_rng(rng)
    # Random subsamples (with replacement: as good for scoring and refitting, and cheaper to draw).
    sub = np.take(p, rng.integers(0, n, sample_size), axis=0) if n > sample_size else p
    ref = np.take(p, rng.integers(0, n, refine_size), axis=0) if n > refine_size else p
    tri = sub[rng.integers(0, len(sub), (iterations, 3))]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(nrm, axis=1)
    good = norm > 1e-9
    nrm = nrm[good] / norm[good, None]
    nrm *= np.sign(nrm[:, 2:3] + 1e-12)
    off = np.einsum("ij,ij->i", nrm, tri[good, 0])
    flat = nrm[:, 2] >= np.cos(np.radians(max_tilt_deg))
    nrm, off = nrm[flat], off[flat]
    if len(nrm) == 0:
        return _no_ground(n, "ransac", "ground: no near-horizontal plane among the RANSAC samples")
    # Preemptive scoring: every hypothesis on the first 500 sample points, the best 20 on all of them.
    pre = (np.abs(sub[:500] @ nrm.T - off) < threshold_m).sum(0)
    top = np.argsort(-pre, kind="stable")[:20]
    score = (np.abs(sub @ nrm[top].T - off[top]) < threshold_m).sum(0)
    best = int(top[np.argmax(score)])
    normal, offset = nrm[best], off[best]
    for _ in range(2):        # least-squares refinement on the inliers (SVD of the centred inliers)
        inl = np.abs(ref @ normal - offset) < threshold_m
        if inl.sum() < 3:
            break
        normal, offset = plane_fit(ref[inl])
    h = p @ normal - offset
    inl = np.abs(h) < threshold_m
    if inl.sum() < min_inliers or normal[2] < np.cos(np.radians(max_tilt_deg)):
        return _no_ground(n, "ransac", f"ground: best plane has {int(inl.sum())} inliers, need {min_inliers}")
    return GroundModel(normal, float(offset), inl, h, "ransac")


def ground_nonflat(points_m, *, cell_m: float = 0.5, window_m: float = 8.0, threshold_m: float = 0.15,
                   min_inliers: int = 50) -> GroundModel:
    """Ground on slopes and uneven terrain: grey opening of the lowest point per cell, then a local surface.

    The lowest point of each ``cell_m`` cell gives a height grid; a grey opening (erosion then dilation) with a
    ``window_m`` window removes objects narrower than the window while keeping planar slopes; cells whose lowest
    point lies within ``threshold_m`` of the opened surface are ground seeds and the surface is filled in from the
    seeds (nearest seed). Points within ``threshold_m`` of the surface are ground. The reported plane is the
    least-squares plane of the ground points.
    """
    p = validate_points(points_m)
    n = len(p)
    if n < 3:
        return _no_ground(n, "nonflat", f"ground: need at least 3 points, got {n}")
    origin = p[:, :2].min(0)
    ij = np.floor((p[:, :2] - origin) / cell_m).astype(np.int64)
    shape = tuple(ij.max(0) + 1)
    if shape[0] * shape[1] > 4_000_000:
        raise InputError(f"points: extent {shape} cells of {cell_m} m is too large for the non-flat ground grid")
    flat_idx = ij[:, 0] * shape[1] + ij[:, 1]
    zmin = np.full(shape[0] * shape[1], np.inf)
    np.minimum.at(zmin, flat_idx, p[:, 2])
    zmin = zmin.reshape(shape)
    occupied = np.isfinite(zmin)
    big = np.where(occupied, zmin, 1e6)
    w = max(3, round(window_m / cell_m) | 1)
    opened = ndimage.grey_dilation(ndimage.grey_erosion(big, size=(w, w), mode="nearest"), size=(w, w), mode="nearest")
    seeds = occupied & (np.abs(zmin - opened) < threshold_m)
    if seeds.sum() < 3:
        return _no_ground(n, "nonflat", "ground: no cell reaches the lower envelope")
    _, (ii, jj) = ndimage.distance_transform_edt(~seeds, return_indices=True)
    surface = zmin[ii, jj]
    h = p[:, 2] - surface[ij[:, 0], ij[:, 1]]
    inl = np.abs(h) < threshold_m
    if inl.sum() < min_inliers:
        return _no_ground(n, "nonflat", f"ground: {int(inl.sum())} points on the surface, need {min_inliers}")
    normal, offset = plane_fit(p[inl])
    return GroundModel(normal, offset, inl, h, "nonflat",
                       grid={"origin": origin, "cell_m": cell_m, "z": surface})
