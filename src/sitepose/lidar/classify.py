"""Cluster classification: a principal-axes descriptor and a scikit-learn random forest.

Classes: ``other`` (debris, clutter), ``scanner`` (the scanning robot itself), ``excavator``, ``target``. The
forest is trained on descriptors of clusters from simulated scans (``models/cluster_descriptors.npz``, made by
:func:`sitepose.studies.lidar_training.build_training_set`); it is fitted once per process from that file (a fixed seed,
about 0.3 s), so no pickled model is shipped.

References
----------
Weinmann M., Jutzi B., Mallet C. (2014), Semantic 3D scene interpretation: a framework combining optimal
neighborhood size selection with relevant features, ISPRS Annals II-3:181-188 (eigenvalue features).
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import numpy as np

from sitepose.errors import ModelWeightsError

__all__ = ["CLASSES", "FEATURE_NAMES", "cluster_descriptors", "load_classifier", "predict_classes", "train_classifier"]

CLASSES = ("other", "scanner", "excavator", "target")
FEATURE_NAMES = ("log_n", "sigma1_m", "sigma2_m", "sigma3_m", "linearity", "planarity", "length_m", "width_m",
                 "height_range_m", "top_m", "bottom_m", "range_m", "axis_verticality")


def cluster_descriptors(points_m: np.ndarray, heights_m: np.ndarray, labels: np.ndarray, n_clusters: int,
                        scanner_xy_m=(0.0, 0.0)) -> np.ndarray:
    """Descriptor (K, 13) of each cluster 0..K-1 (points with label -1 are ignored), vectorised over clusters.

    Principal axes come from each cluster's 3D covariance (eigenvalues as standard deviations, linearity,
    planarity, verticality of the main axis); length and width are the 2D principal extents (4 sigma) seen from
    above; heights are above the ground.
    """
    k = int(n_clusters)
    ok = labels >= 0
    lab, p, h = labels[ok], points_m[ok], heights_m[ok]
    n = np.bincount(lab, minlength=k).astype(float)
    nn = np.maximum(n, 1)
    mean = np.stack([np.bincount(lab, p[:, i], k) for i in range(3)], 1) / nn[:, None]
    d = p - mean[lab]
    cov = np.empty((k, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(lab, d[:, i] * d[:, j], k) / nn
    w, v = np.linalg.eigh(cov)
    sig = np.sqrt(np.clip(w[:, ::-1], 0, None))
    s1 = np.maximum(sig[:, 0], 1e-6)
    w2, _ = np.linalg.eigh(cov[:, :2, :2])
    top = np.full(k, -np.inf)
    bottom = np.full(k, np.inf)
    np.maximum.at(top, lab, h)
    np.minimum.at(bottom, lab, h)
    rng = np.hypot(mean[:, 0] - scanner_xy_m[0], mean[:, 1] - scanner_xy_m[1])
    return np.stack([np.log(nn), sig[:, 0], sig[:, 1], sig[:, 2], (sig[:, 0] - sig[:, 1]) / s1,
                     (sig[:, 1] - sig[:, 2]) / s1, 4 * np.sqrt(np.clip(w2[:, 1], 0, None)),
                     4 * np.sqrt(np.clip(w2[:, 0], 0, None)), top - bottom, top, bottom, rng,
                     np.abs(v[:, 2, 2])], 1)


def train_classifier(features: np.ndarray, classes: np.ndarray, seed: int = 0):
    """A random forest on descriptors (M, 13) and class indices (M,) into ``CLASSES``."""
    from sklearn.ensemble import RandomForestClassifier

    clf = RandomForestClassifier(n_estimators=12, max_depth=10, min_samples_leaf=2, class_weight="balanced",
                                 random_state=seed, n_jobs=1)
    return clf.fit(np.asarray(features, float), np.asarray(classes, int))


def predict_classes(classifier, features: np.ndarray) -> np.ndarray:
    """The forest's own ``predict`` (the class of the largest mean tree probability), without its input checks and
    joblib dispatch: for the few dozen clusters of an update those cost 5 ms, more than the trees."""
    if not hasattr(classifier, "estimators_"):   # another scikit-learn classifier
        return classifier.predict(features)
    x = np.asarray(features, dtype=np.float32)   # the trees' own dtype
    proba = np.zeros((len(x), len(classifier.classes_)))
    for tree in classifier.estimators_:
        proba += tree.predict_proba(x, check_input=False)
    return classifier.classes_.take(np.argmax(proba, axis=1))


@lru_cache(maxsize=1)
def load_classifier():
    """The shipped classifier, fitted from the shipped simulated-scan descriptors."""
    path = resources.files("sitepose.lidar") / "models" / "cluster_descriptors.npz"
    try:
        with resources.as_file(path) as f, np.load(f) as data:
            x, y = data["features"], data["classes"]
    except (FileNotFoundError, OSError, KeyError) as exc:
        raise ModelWeightsError(f"{path}: cannot read the cluster classifier's training set ({exc}); "
                                "rebuild it with `python -m sitepose.studies.lidar_training`") from None
    return train_classifier(x, y)
