"""Ground removal, then the voxel grid on what stands above the ground: the segmentation front end of an update.

The ground is found on the raw points (RANSAC scores and refines on random subsamples, so its cost hardly grows
with the cloud), and only the points above it are voxelised. In a VLP-16 update about 90 % of the points are
ground, so this order does a tenth of the voxel grid's work of the study's order (voxel grid, then ground); the
local planes under the machines use an even sample of the raw ground returns.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sitepose.errors import InputError
from sitepose.lidar.ground import GroundModel, Voxels, ground_nonflat, ground_ransac, voxel_downsample

__all__ = ["BELOW_GROUND_M", "Segmentation", "segment_cloud"]

# Points this far below the ground surface are multipath or noise: neither ground nor objects.
BELOW_GROUND_M = -0.3
# Ground points kept for the local planes under machines and end effectors (an even stride through the cloud).
_GROUND_SAMPLE = 30_000


@dataclass(frozen=True)
class Segmentation:
    """Ground on the raw points and the voxels (M, 3) of the points above it.

    ``above`` holds the raw indices that were voxelised (``voxels.inverse`` maps them to voxels), ``heights_m``
    each voxel's height above the ground surface, ``ground_points_m`` a sample of the ground returns,
    ``timing_s`` the time of the two steps.
    """

    ground: GroundModel
    voxels: Voxels
    above: np.ndarray
    heights_m: np.ndarray
    ground_points_m: np.ndarray
    timing_s: dict = field(default_factory=dict, compare=False)

    @property
    def points_m(self) -> np.ndarray:
        return self.voxels.points_m


def segment_cloud(points_m: np.ndarray, *, voxel_m: float = 0.1, method: str = "ransac",
                  threshold_m: float = 0.12, seed: int = 0) -> Segmentation | GroundModel:
    """Split finite points (N, 3), scan frame, into ground and the voxels above it.

    Returns the falsy ground model (with its reason) when no ground is found.
    """
    t0 = time.perf_counter()
    if method == "ransac":
        ground = ground_ransac(points_m, threshold_m=threshold_m, rng=seed)
    elif method == "nonflat":
        ground = ground_nonflat(points_m, threshold_m=threshold_m)
    else:
        raise InputError(f"ground: must be 'ransac' or 'nonflat', got {method!r}")
    if not ground:
        return ground
    t1 = time.perf_counter()
    above = np.flatnonzero(~ground.inliers & (ground.heights_m > BELOW_GROUND_M))
    vox = voxel_downsample(np.take(points_m, above, axis=0), voxel_m, finite=False)
    g = np.flatnonzero(ground.inliers)
    g = g[:: max(1, len(g) // _GROUND_SAMPLE)]
    heights = ground.height_of(vox.points_m)
    return Segmentation(ground, vox, above, heights, np.take(points_m, g, axis=0),
                        {"ground": t1 - t0, "voxel": time.perf_counter() - t1})
