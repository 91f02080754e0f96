"""Objects standing on the ground beside a machine, cut out of the machine's cluster.

A load or a pile just beyond the tool joins the machine's cluster wherever the tool comes within the clustering
tolerance of it; the machine fit then takes it for the tool and the target is lost. Such an object stands on the
ground apart from the machine's undercarriage, and above it lies either nothing or a gap before the tool:

1. the cluster's points near the ground are grouped at ``body_gap_m`` (a machine's two tracks and its car body
   stay one group);
2. each group's column is the cluster's points over its footprint (its xy bounding box grown by ``margin_m``):
   its first vertical gap of ``gap_m`` from the ground up gives the object's top; the object is the group with the
   cluster's points below that top linked to it (steps of ``link_m``);
3. where the cluster has several groups, the one with the most points is the undercarriage and every other is an
   object, unless the object reaches the undercarriage below its top (a second track, linked through the car body)
   or its column rises to ``max_height_m`` without a gap (the arm reaching down: a bucket on the ground);
4. a cluster with one group is a body or an object on its own (seen in pieces where it shadows itself); the
   object is cut out only where it is as low as an object (``max_object_m``) and the rest of the cluster stands
   off the ground and rises well above the object's top (a link of the arm, not another face of the object).
"""

from __future__ import annotations

import numpy as np

from sitepose.lidar.clusters import euclidean_clusters

__all__ = ["ground_objects", "target_pieces"]


def ground_objects(points_m, heights_m, *, low_m: float = 0.3, body_gap_m: float = 1.0, min_points: int = 8,
                   margin_m: float = 0.15, gap_m: float = 0.25, max_height_m: float = 2.5,
                   max_object_m: float = 1.3, link_m: float = 0.2) -> list[np.ndarray]:
    """Index arrays into ``points_m`` (N, 3) of the objects standing on the ground apart from the body; heights_m
    (N,) is each point's height above the ground. Empty where there is nothing to cut out."""
    p = np.asarray(points_m, float)
    h = np.asarray(heights_m, float)
    low = np.flatnonzero(h < low_m)
    if len(low) < min_points:
        return []
    lab = euclidean_clusters(p[low], body_gap_m, min_points)
    groups = int(lab.max()) + 1
    out = []
    for g in range(1 if groups > 1 else 0, groups):       # labels are ordered by size: 0 is the undercarriage
        foot = p[low[lab == g], :2]
        lo, hi = foot.min(0) - margin_m, foot.max(0) + margin_m
        col = np.flatnonzero(((p[:, :2] >= lo) & (p[:, :2] <= hi)).all(1))
        z = np.sort(h[col])
        steps = np.flatnonzero(np.diff(z) > gap_m)
        top = z[steps[0]] if len(steps) else z[-1]
        below = np.flatnonzero(h <= top)
        comp = euclidean_clusters(p[below], link_m, 1)
        obj = below[np.isin(comp, np.unique(comp[np.isin(below, low[lab == g])]))]
        if groups > 1:       # apart from the undercarriage (a second track is linked to it through the car body)
            cut = (len(steps) > 0 or top < max_height_m) and not np.isin(low[lab == 0], obj).any()
        else:
            rest = np.setdiff1d(np.arange(len(p)), obj)
            cut = (top <= max_object_m and len(rest) >= min_points and h[rest].min() >= low_m
                   and h[rest].max() > top + 2 * gap_m)
        if cut:
            out.append(obj)
    return out


def target_pieces(points_m, heights_m, targets, pieces, *, gap_m: float = 0.6,
                  top_tol_m: float = 0.1) -> list[np.ndarray]:
    """Pieces of one target seen apart joined: its faces, its top's scan rings (at 15-20 m from a scanner 3 m up
    they lie half a metre apart), the strip of a corner.

    ``targets`` and ``pieces`` are index arrays into ``points_m`` (N, 3), ``heights_m`` (N,) the heights above the
    ground. Targets within ``gap_m`` of each other are one target; a piece within ``gap_m`` of a target joins it
    when it rises no higher than that target's top plus ``top_tol_m`` (nothing of a box stands above its top; a
    tool or link over a load does); pieces within ``gap_m`` of each other and as high (within ``top_tol_m``: the
    rings of one top face) join together, and a piece near two targets joins them. Returns the joined targets' index
    arrays (each sorted, without repeats), largest first.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    p, h = np.asarray(points_m, float), np.asarray(heights_m, float)
    targets = [np.asarray(t, int) for t in targets if len(t)]
    if not targets:
        return []
    nt = len(targets)
    at = np.concatenate(targets)
    owner = np.repeat(np.arange(nt), [len(t) for t in targets])
    top = np.array([h[t].max() for t in targets])
    lo = np.array([p[t].min(0) for t in targets])
    hi = np.array([p[t].max(0) for t in targets])
    edges = [np.empty((0, 2), int)]
    for i in range(nt):                                             # targets within gap_m of each other
        for j in range(i + 1, nt):
            if (np.maximum(lo[i] - hi[j], lo[j] - hi[i]) <= gap_m).all():
                d, _ = cKDTree(p[targets[j]]).query(p[targets[i]], distance_upper_bound=gap_m)
                if np.isfinite(d).any():
                    edges.append(np.array([[i, j]]))
    tree = cKDTree(p[at])
    near = [np.asarray(q, int) for q in pieces if len(q)]           # only pieces within a few gaps of a target
    if near:
        d, _ = tree.query(p[[q[0] for q in near]], distance_upper_bound=3 * gap_m + 2.0)
        near = [q for q, x in zip(near, d) if np.isfinite(x)]
    pieces = near
    if pieces:
        at_q = np.concatenate(pieces)
        of_q = np.repeat(np.arange(len(pieces)), [len(q) for q in pieces])
        top_q = np.array([h[q].max() for q in pieces])
        d, j = tree.query(p[at_q], distance_upper_bound=gap_m)     # a piece by a target no higher than its top
        ok = np.isfinite(d)
        pair = np.unique(np.column_stack([of_q[ok], owner[j[ok]]]), axis=0)
        pair = pair[top_q[pair[:, 0]] <= top[pair[:, 1]] + top_tol_m]
        edges.append(np.column_stack([nt + pair[:, 0], pair[:, 1]]))
        pq = cKDTree(p[at_q]).query_pairs(gap_m, output_type="ndarray")   # pieces as high as each other (the
        a, b = of_q[pq[:, 0]], of_q[pq[:, 1]]                              # rings of one top face) link up
        keep = (a != b) & (np.abs(top_q[a] - top_q[b]) <= top_tol_m)
        edges.append(np.column_stack([nt + a[keep], nt + b[keep]]))
    e = np.concatenate(edges).astype(int)
    n = nt + len(pieces)
    _, comp = connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)), directed=False)
    parts = targets + pieces
    out = [np.unique(np.concatenate([parts[i] for i in np.flatnonzero(comp == g)])) for g in np.unique(comp[:nt])]
    return sorted(out, key=len, reverse=True)
