"""Figures of the shared excavator model: the arm at a few poses and the tip-error maps."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from sitepose.core.kinematics import MachineGeometry, forward_kinematics, tip_error

__all__ = ["arm_poses_figure", "tip_error_figure", "tip_error_grid"]


def arm_poses_figure(geometry: MachineGeometry, poses_deg: list[tuple[float, float, float]]):
    """Side view of the arm (radial distance against height) at the given (boom, stick, bucket) poses in degrees."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for boom, stick, bucket in poses_deg:
        kp = forward_kinematics(geometry, np.radians([0, boom, stick, bucket]))
        ax.plot(kp[:, 0], kp[:, 2], "-o", label=f"boom {boom:g}, stick {stick:g}, bucket {bucket:g} deg")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("reach x (m)")
    ax.set_ylabel("height z (m)")
    ax.set_title(f"{geometry.name}: forward kinematics")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    return fig


def tip_error_grid(geometry: MachineGeometry, sigma_deg: float, angles: str, point: str = "stick_bucket",
                   boom_deg=np.arange(0, 91, 5), stick_deg=np.arange(0, -91, -5)) -> np.ndarray:
    """First-order RMS error (m) of ``point`` over a boom x stick grid, shape (len(stick_deg), len(boom_deg))."""
    sig = np.radians([0.0, sigma_deg, sigma_deg, 0.0])
    return np.array([[tip_error(geometry, np.radians([0, b, s, 0]), sig, point=point, angles=angles,
                                n_samples=0).rms_first_order_m for b in boom_deg] for s in stick_deg])


def tip_error_figure(geometry: MachineGeometry, sigma_deg: float, out_path: Path | None = None):
    """Bucket-pin error over boom and stick angles: a map for relative-angle sensors, and the three rules compared."""
    boom = np.arange(0, 91, 5)
    stick = np.arange(0, -91, -5)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    grid = tip_error_grid(geometry, sigma_deg, "relative", boom_deg=boom, stick_deg=stick) * 100
    im = ax.imshow(grid, origin="upper", aspect="auto", extent=[boom[0], boom[-1], stick[-1], stick[0]], cmap="viridis")
    cs = ax.contour(boom, stick, grid, colors="w", linewidths=0.6)
    ax.clabel(cs, fmt="%.1f", fontsize=7)
    ax.set_title("relative joint angles measured: bucket-pin RMS (cm)", fontsize=9)
    ax.set_xlabel("boom (deg)")
    ax.set_ylabel("stick relative to boom (deg)")
    fig.colorbar(im, ax=ax)
    absolute = tip_error_grid(geometry, sigma_deg, "absolute", boom_deg=boom[:1], stick_deg=stick)[:, 0] * 100
    ax2.plot(stick, grid.max(axis=1), label="relative joint angles (encoders), any boom")
    ax2.plot(stick, absolute, label="absolute inclinations (markers, IMU, LiDAR), any boom")
    ax2.axhline(geometry.boom_m * np.radians(sigma_deg) * 100, color="k", ls="--", label="study's rule: boom x error")
    ax2.set_xlabel("stick relative to boom (deg)")
    ax2.set_ylabel("bucket-pin RMS error (cm)")
    ax2.set_title(f"{geometry.name}, {sigma_deg} deg on boom and stick", fontsize=9)
    ax2.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1)
    ax2.grid(alpha=0.3)
    return fig
