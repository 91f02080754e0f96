"""Training set for the cluster classifier: descriptors of clusters in simulated scans, labelled by truth.

Run ``python -m sitepose.studies.lidar_training`` to rebuild ``models/cluster_descriptors.npz`` (about a minute) and
print the held-out confusion matrix.
"""

from __future__ import annotations

from importlib import resources

import numpy as np

from sitepose.lidar.classify import CLASSES, FEATURE_NAMES, cluster_descriptors, train_classifier
from sitepose.lidar.clusters import euclidean_clusters
from sitepose.lidar.segment import segment_cloud

__all__ = ["TRUTH_TO_CLASS", "build_training_set", "confusion_matrix", "scan_clusters"]

# Simulator labels (studies.lidar_scene.LABELS: ground, scanner, excavator, target, debris) to classes.
TRUTH_TO_CLASS = np.array([CLASSES.index("other"), CLASSES.index("scanner"), CLASSES.index("excavator"),
                           CLASSES.index("target"), CLASSES.index("other")])


def scan_clusters(points_m, point_labels, voxel_m=0.1, seed=0):
    """Descriptors (K, 13) and truth classes (K,) of the clusters of one labelled scan, as the pipeline cuts them."""
    p = np.asarray(points_m, float)
    ok = np.isfinite(p).all(1)
    seg = segment_cloud(p[ok], voxel_m=voxel_m, seed=seed)
    if not seg:
        return np.zeros((0, len(FEATURE_NAMES))), np.zeros(0, int)
    nv = len(seg.points_m)
    point_class = np.asarray(point_labels)[ok][seg.above]
    votes = np.bincount(seg.voxels.inverse * 5 + point_class, minlength=nv * 5).reshape(nv, 5)
    vlab = votes.argmax(1)
    labels = euclidean_clusters(seg.points_m, 0.15, 5)
    k = int(labels.max()) + 1 if len(labels) else 0
    feats = cluster_descriptors(seg.points_m, seg.heights_m, labels, k)
    cls = np.array([np.bincount(TRUTH_TO_CLASS[vlab[labels == c]], minlength=len(CLASSES)).argmax()
                    for c in range(k)], int)
    return feats, cls


def build_training_set(n_scenes: int = 36, seed: int = 100, progress=None):
    """Descriptors and classes from ``n_scenes`` random simulated scenes (one or two machines, slopes, debris)."""
    from sitepose.studies.lidar_scene import random_scene, simulate_update

    rng = np.random.default_rng(seed)
    xs, ys = [], []
    for i in range(n_scenes):
        scene = random_scene(rng, n_excavators=1 + i % 2, moving=bool(i % 3))
        u = simulate_update(scene, rng=rng, n_slices=2)
        f, c = scan_clusters(u.points_m, u.labels, seed=i)
        xs.append(f)
        ys.append(c)
        if progress:
            progress(i)
    return np.concatenate(xs), np.concatenate(ys)


def confusion_matrix(truth, predicted) -> np.ndarray:
    """Counts (C, C): row = truth class, column = predicted class, in ``CLASSES`` order."""
    m = np.zeros((len(CLASSES), len(CLASSES)), int)
    np.add.at(m, (np.asarray(truth, int), np.asarray(predicted, int)), 1)
    return m


def main() -> None:
    x, y = build_training_set(progress=lambda i: print(f"scene {i}", flush=True))
    xt, yt = build_training_set(n_scenes=12, seed=999)
    cm = confusion_matrix(yt, train_classifier(x, y).predict(xt))
    print("classes", CLASSES)
    print("held-out confusion (rows truth, columns predicted)\n", cm)
    out = resources.files("sitepose.lidar") / "models" / "cluster_descriptors.npz"
    np.savez_compressed(str(out), features=x.astype(np.float32), classes=y.astype(np.int8), confusion=cm)
    print("wrote", out, x.shape)


if __name__ == "__main__":
    main()
