"""The marker-less study's trajectory comparison, re-created: the bucket visits 16 points, 10 times, each repeat
seen by a camera from a different orientation; bucket X/Y/Z from vision (kinematic fit, and the lifting network
when given), from the four fused IMUs, and the truth; cumulative error per axis. Written as CSV and plots.

The vision estimates here come from the true keypoints projected into each camera plus 2D errors drawn from the
keypoint detector's measured error model (:class:`sitepose.keypoints.lifting.NoiseModel`), not from rendered
images; ``keypoint_noise`` should be the model measured by ``sitepose keypoints evaluate``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import MachineGeometry, forward_kinematics
from sitepose.core.transforms import look_at
from sitepose.imu.fuse import fuse_imus
from sitepose.imu.simulate import ImuNoise, simulate_imus, waypoint_trajectory

__all__ = ["TrajectoryComparison", "compare_trajectory", "study_points"]


def study_points(geometry: MachineGeometry) -> np.ndarray:
    """16 joint configurations (rad): 4 swing angles x 4 arm poses inside the machine's limits."""
    lo, hi = np.asarray(geometry.limits.lower_rad), np.asarray(geometry.limits.upper_rad)
    arm = [lo[1:] + (hi[1:] - lo[1:]) * f for f in ((0.45, 0.6, 0.5), (0.6, 0.45, 0.4), (0.35, 0.7, 0.6),
                                                     (0.55, 0.55, 0.7))]
    swings = np.radians([-30.0, -10.0, 10.0, 30.0])
    return np.array([[s, *a] for s in swings for a in arm])


@dataclass(frozen=True)
class TrajectoryComparison:
    """Per visit (160 rows): repeat, point, truth / vision / lifting / IMU bucket tip (m, machine frame)."""

    repeat: np.ndarray
    point: np.ndarray
    truth_m: np.ndarray
    vision_m: np.ndarray
    lifting_m: np.ndarray | None
    imu_m: np.ndarray

    def errors_mm(self) -> dict:
        out = {"vision_fit": np.linalg.norm(self.vision_m - self.truth_m, axis=1) * 1000,
               "imu": np.linalg.norm(self.imu_m - self.truth_m, axis=1) * 1000}
        if self.lifting_m is not None:
            out["vision_lifting"] = np.linalg.norm(self.lifting_m - self.truth_m, axis=1) * 1000
        return out

    def summary(self) -> dict:
        e = self.errors_mm()
        return {f"mean_tip_err_{k}_mm": float(np.nanmean(v)) for k, v in e.items()}

    def write_csv(self, path: str | Path) -> Path:
        from sitepose.io.results import write_text_atomic

        cols = ["repeat", "point", "truth_x_m", "truth_y_m", "truth_z_m", "vision_x_m", "vision_y_m", "vision_z_m",
                "imu_x_m", "imu_y_m", "imu_z_m"]
        if self.lifting_m is not None:
            cols += ["lifting_x_m", "lifting_y_m", "lifting_z_m"]
        lines = [",".join(cols)]
        for i in range(len(self.repeat)):
            vals = [self.repeat[i], self.point[i], *self.truth_m[i], *self.vision_m[i], *self.imu_m[i]]
            if self.lifting_m is not None:
                vals += list(self.lifting_m[i])
            lines.append(",".join(str(int(v)) if j < 2 else f"{v:.4f}" for j, v in enumerate(vals)))
        return write_text_atomic(path, "\n".join(lines) + "\n")

    def figure(self):
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
        x = np.arange(len(self.repeat))
        series = [("truth", self.truth_m, "k"), ("vision (fit)", self.vision_m, "tab:blue"),
                  ("IMU", self.imu_m, "tab:red")]
        if self.lifting_m is not None:
            series.insert(2, ("vision (lifting)", self.lifting_m, "tab:green"))
        for j, axis in enumerate("XYZ"):
            ax = axes[0, j]
            for name, v, c in series:
                ax.plot(x, v[:, j], ".-" if name == "truth" else ".", color=c, ms=3, lw=0.6, label=name)
            ax.set_title(f"bucket {axis} (m)")
            ax2 = axes[1, j]
            for name, v, c in series[1:]:
                ax2.plot(x, np.nancumsum(np.abs(v[:, j] - self.truth_m[:, j])), color=c, label=name)
            ax2.set_title(f"cumulative |error| {axis} (m)")
            ax2.set_xlabel("visit (16 points x 10 repeats)")
        axes[0, 0].legend(fontsize=7)
        fig.tight_layout()
        return fig


def compare_trajectory(geometry: MachineGeometry, keypoint_noise=None, *, lifting_net=None, distance_m: float = 10.0,
                       repeats: int = 10, imu_noise: ImuNoise | None = None, rng=None,
                       camera: PinholeCamera | None = None) -> TrajectoryComparison:
    """Run the comparison; see the module docstring. One continuous IMU recording covers all repeats."""
    from sitepose.keypoints.kinematic_fit import fit_excavator
    from sitepose.keypoints.lifting import NoiseModel, lift

    rng = np.random.default_rng(rng)
    noise = keypoint_noise or NoiseModel()
    pts = study_points(geometry)
    t, q, marks = waypoint_trajectory(pts, repeats=repeats)
    imu = simulate_imus(t, q, geometry, imu_noise, rng)
    fused = fuse_imus(imu, geometry, initial_q_rad=q[0])
    truth = forward_kinematics(geometry, q[marks])[:, 3]
    imu_tip = fused.tip_m[marks]
    cam = camera or PinholeCamera.from_fov(1024, 1024, 2 * np.degrees(np.arctan(0.5 * 1.4 * 4 / distance_m)))
    vision = np.full_like(truth, np.nan)
    lifted = np.full_like(truth, np.nan) if lifting_net is not None else None
    centre = np.array([0.5 * geometry.lengths_m.sum() * 0.6, 0.0, geometry.boom_foot_z_m + 0.3 * geometry.boom_m])
    for v, m in enumerate(marks):
        rep = v // len(pts)
        az = np.radians(-60 + 120 * rep / max(repeats - 1, 1)) + np.pi / 2   # each repeat from another side
        eye = centre + np.array([distance_m * np.cos(az), distance_m * np.sin(az), 0.0])
        eye[2] = 1.5 + 0.3 * rep
        wfc = look_at(eye, centre)
        kw = forward_kinematics(geometry, q[m])
        uv = cam.project(wfc.inverse().apply(kw))
        uv_noisy = noise.apply(uv[None], rng)[0]
        f = fit_excavator(uv_noisy, cam, wfc, geometry)
        if f.success:
            vision[v] = f.keypoints_world_m[3]
        if lifted is not None:
            lifted[v] = wfc.apply(lift(lifting_net, uv_noisy, cam, geometry, wfc))[3]
    rep_idx = np.arange(len(marks)) // len(pts)
    pt_idx = np.arange(len(marks)) % len(pts)
    return TrajectoryComparison(rep_idx, pt_idx, truth, vision, lifted, imu_tip)
