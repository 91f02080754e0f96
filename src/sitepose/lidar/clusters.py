"""Euclidean clustering (connected components at a distance tolerance), incremental across scans, stable ids.

Neighbours come from a grid of tolerance-sized cells (compiled, union-find); on voxelised points each point has at
most a few dozen neighbours, so memory stays linear in the points (no all-pairs lists).

References
----------
Rusu R.B. (2009), Semantic 3D object maps for everyday manipulation in human living environments, PhD thesis,
TU Munich, section 6.2 (Euclidean cluster extraction).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from sitepose.errors import InputError
from sitepose.lidar.ground import finite_rows, validate_points

__all__ = ["ClusterTracker", "IncrementalClusters", "euclidean_clusters"]


@numba.njit(cache=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True)
def _link_cells(p, order, st, a, b, t2, parent):
    """Union the points of sorted cell ``a`` with those of cell ``b`` within sqrt(t2) (``b == a``: pairs once)."""
    for ia in range(st[a], st[a + 1]):
        i = order[ia]
        for ib in range(ia + 1 if b == a else st[b], st[b + 1]):
            j = order[ib]
            dx, dy, dz = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
            if dx * dx + dy * dy + dz * dz <= t2:
                ri, rj = _find(parent, i), _find(parent, j)
                if ri != rj:
                    parent[max(ri, rj)] = min(ri, rj)


def _cell_order(p, tolerance_m):
    """Each point's cell key (N,) on a grid of ``tolerance_m`` cells, the order sorting them, the keys sorted, and
    the key strides (one cell in y, one in z)."""
    c = np.floor((p - p.min(0)) / tolerance_m).astype(np.int64) + 1         # a free cell at either end
    ny, nz = int(c[:, 1].max()) + 2, int(c[:, 2].max()) + 2
    key = (c[:, 0] * ny + c[:, 1]) * nz + c[:, 2]
    order = np.argsort(key, kind="stable")
    return order, key[order], ny, nz


@numba.njit(cache=True)
def _grid_components(p, tolerance_m, order, ks, ny, nz):
    """Connected components (N,) of points linked within ``tolerance_m``, numbered in the order of their first
    point (as SciPy's ``connected_components``): points sorted by tolerance-sized cell (``order``, sorted keys
    ``ks`` and strides from :func:`_cell_order`), each cell against itself and the 13 neighbours after it (the next
    cell up, and three cells of each of 4 neighbour columns, found by pointers that only move forward),
    union-find.

    Written by hand: cKDTree's pairs plus a sparse graph took 6.5 ms on a 12,800-voxel update, this 2 ms."""
    n = p.shape[0]
    st = np.empty(n + 1, np.int64)
    m = 0
    for i in range(n):
        if i == 0 or ks[i] != ks[i - 1]:
            st[m] = i
            m += 1
    st[m] = n
    cells = ks[st[:m]]
    parent = np.arange(n)
    t2 = tolerance_m * tolerance_m
    columns = np.array([(0 * ny + 1) * nz, (1 * ny - 1) * nz, (1 * ny + 0) * nz, (1 * ny + 1) * nz])
    ptr = np.zeros(4, np.int64)
    for a in range(m):
        _link_cells(p, order, st, a, a, t2, parent)
        if a + 1 < m and cells[a + 1] == cells[a] + 1:
            _link_cells(p, order, st, a, a + 1, t2, parent)
        for o in range(4):
            k_lo, k_hi = cells[a] + columns[o] - 1, cells[a] + columns[o] + 1
            while ptr[o] < m and cells[ptr[o]] < k_lo:
                ptr[o] += 1
            b = ptr[o]
            while b < m and cells[b] <= k_hi:
                _link_cells(p, order, st, a, b, t2, parent)
                b += 1
    comp = np.empty(n, np.int64)
    ids = np.full(n, -1, np.int64)
    k = 0
    for i in range(n):
        r = _find(parent, i)
        if ids[r] < 0:
            ids[r] = k
            k += 1
        comp[i] = ids[r]
    return comp


def euclidean_clusters(points_m, tolerance_m: float = 0.15, min_points: int = 5) -> np.ndarray:
    """Cluster label per point (N,), -1 for clusters smaller than ``min_points``; labels ordered by size.

    Two points share a cluster when a chain of points links them with steps of at most ``tolerance_m``; a point
    with a non-finite coordinate is in none (-1).
    """
    p = validate_points(points_m)
    if not (tolerance_m > 0):
        raise InputError(f"tolerance_m: must be > 0, got {tolerance_m}")
    finite = finite_rows(p)
    if not finite.all():
        labels = np.full(len(p), -1, np.int64)
        labels[finite] = euclidean_clusters(p[finite], tolerance_m, min_points)
        return labels
    n = len(p)
    if n == 0:
        return np.zeros(0, np.int64)
    comp = _grid_components(p, float(tolerance_m), *_cell_order(p, float(tolerance_m)))
    sizes = np.bincount(comp)
    order = np.argsort(-sizes, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    labels = rank[comp]
    labels[sizes[comp] < min_points] = -1
    return labels


@dataclass
class IncrementalClusters:
    """Euclidean clusters kept up to date as parts of a sweep arrive, with ids that never change.

    Each added batch is voxelised (``voxel_m``); a voxel joins the clusters of existing voxels within
    ``tolerance_m``, merging them. A cluster's id is the insertion index of its first voxel, so ids are stable as
    data arrives and a merge keeps the older id. The final labels equal :func:`euclidean_clusters` on all voxels.
    """

    tolerance_m: float = 0.15
    voxel_m: float = 0.1
    _keys: dict = field(default_factory=dict)
    _pts: list = field(default_factory=list)
    _parent: list = field(default_factory=list)

    def _find(self, i: int) -> int:
        parent = self._parent
        root = i
        while parent[root] != root:
            root = parent[root]
        while parent[i] != root:
            parent[i], i = root, parent[i]
        return root

    def _union(self, a: int, b: int) -> None:
        ra, rb = self._find(a), self._find(b)
        if ra != rb:
            self._parent[max(ra, rb)] = min(ra, rb)

    def add(self, points_m) -> None:
        """Add a batch of points (N, 3); non-finite rows are ignored."""
        p = validate_points(points_m)
        p = p[np.isfinite(p).all(1)]
        if len(p) == 0:
            return
        k = np.floor(p / self.voxel_m).astype(np.int64)
        uk, inv = np.unique(k, axis=0, return_inverse=True)
        inv = inv.ravel()
        cent = np.stack([np.bincount(inv, p[:, i]) for i in range(3)], 1) / np.bincount(inv)[:, None]
        start = len(self._pts)
        new = []
        for key, c in zip(map(tuple, uk), cent):
            if key not in self._keys:
                self._keys[key] = len(self._pts)
                self._pts.append(c)
                self._parent.append(len(self._parent))
                new.append(self._keys[key])
        if not new:
            return
        allp = np.asarray(self._pts)
        tree = cKDTree(allp)
        for i, nb in zip(new, tree.query_ball_point(allp[start:], self.tolerance_m)):
            for j in nb:
                if j != i:
                    self._union(i, j)

    @property
    def points_m(self) -> np.ndarray:
        return np.asarray(self._pts).reshape(-1, 3)

    def labels(self) -> np.ndarray:
        """Stable cluster id per stored voxel (M,)."""
        return np.array([self._find(i) for i in range(len(self._parent))], np.int64)


@dataclass
class ClusterTracker:
    """Stable ids for objects across updates: match each new cluster to last update's by centroid distance.

    A cluster within ``gate_m`` of a previous centroid (Hungarian assignment) keeps that id; others get new ids.
    """

    gate_m: float = 1.0
    _next: int = 0
    _last: dict = field(default_factory=dict)

    def assign(self, centroids_m, kinds=None) -> list[int]:
        c = np.asarray(centroids_m, float).reshape(-1, 3)
        kinds = list(kinds) if kinds is not None else [None] * len(c)
        ids = [-1] * len(c)
        prev = list(self._last.items())
        if prev and len(c):
            pc = np.array([v[0] for _, v in prev])
            cost = np.linalg.norm(c[:, None, :2] - pc[None, :, :2], axis=-1)
            bad = np.array([[kinds[i] != v[1] for _, v in prev] for i in range(len(c))])
            cost = np.where(bad | (cost > self.gate_m), 1e6, cost)
            r, k = linear_sum_assignment(cost)
            for i, j in zip(r, k):
                if cost[i, j] < 1e6:
                    ids[i] = prev[j][0]
        for i in range(len(c)):
            if ids[i] < 0:
                ids[i] = self._next
                self._next += 1
        self._last = {ids[i]: (c[i], kinds[i]) for i in range(len(c))}
        return ids
