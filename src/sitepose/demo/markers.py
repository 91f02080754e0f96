"""Demo section of the marker stage: a synthetic digging sequence tracked with both methods."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from sitepose.io.report import Section, save_figure, table_html, video_html
from sitepose.io.video import Frame
from sitepose.markers.overlay import draw_overlay
from sitepose.markers.rig import rig_from_dict
from sitepose.markers.track import MarkerTracker
from sitepose.synthetic.marker_scene import (
    MarkerLayout,
    make_marker_scene,
    render_marker_frame,
    scene_rig_dict,
    sweep_inclinations_deg,
)

LINKS = ("boom", "stick", "bucket")


def demo_sequence(n: int = 60, off_normal_deg: float = 20.0, rng=None, hide=(25, 35)):
    """Frames (BGR), truth (n, 3) deg and the scene: 1280x720, 6 m, 6 in tags, tag 1 hidden in ``hide``."""
    rng = np.random.default_rng(rng)
    scene = make_marker_scene(off_normal_deg=off_normal_deg, distance_m=6.0, noise_sigma=3.0, blur_sigma_px=0.6,
                              layout=MarkerLayout(bucket_ids=(4, 5), bucket_center_m=0.45, bucket_spacing_m=0.5),
                              aim_inclinations_deg=(30.0, -60.0, -40.0), rng=rng)
    truth, rates = sweep_inclinations_deg(n, 30.0, (30.0, -60.0, -40.0), (6.0, 8.0, 10.0), (3.0, 2.5, 2.0))
    frames = []
    for i in range(n):
        fr = render_marker_frame(scene, truth[i], rates_deg_s=rates[i], exposure_s=0.008, rng=rng)
        img = fr.image
        if hide[0] <= i < hide[1] and 1 in fr.corners_px:  # an occluded boom tag: the link falls back to one tag
            cv2.fillConvexPoly(img, np.round(fr.corners_px[1] * 1.0).astype(np.int32), (110, 110, 110))
            c = fr.corners_px[1].mean(0)
            cv2.circle(img, tuple(int(v) for v in c), int(np.ptp(fr.corners_px[1][:, 0]) * 0.8), (110, 110, 110), -1)
        frames.append(img)
    return frames, truth, scene


def _write_overlay_video(path: Path, frames, dets, recs, rig) -> None:
    """The tracked sequence as an H.264 video at half size, for the report to embed."""
    from sitepose.io.video_writer import VideoWriter

    video = VideoWriter(path, fps=15.0, frame_size=(640, 360))
    for im, d, r in zip(frames, dets, recs, strict=True):
        video.write(cv2.resize(draw_overlay(im, d, rig, r), (640, 360), interpolation=cv2.INTER_AREA))
    video.release()


def demo_section(out_dir: Path, rng: np.random.Generator) -> Section:
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    frames, truth, scene = demo_sequence(rng=rng)
    rig_dict = scene_rig_dict(scene)
    results, rows, overlay = {}, [], None
    for method in ("planar", "pnp"):
        tracker = MarkerTracker(rig_from_dict(rig_dict), method)
        t0 = time.perf_counter()
        recs, dets = [], []
        for i, im in enumerate(frames):
            recs.append(tracker.process(Frame(i, i / 30.0, im)))
            dets.append(tracker.last_detections)
        fps = len(frames) / (time.perf_counter() - t0)
        if method == "pnp":   # drawn after the timing: frame 28 is inside the occlusion (the boom from one tag)
            overlay = draw_overlay(frames[28], dets[28], tracker.rig, recs[28])
            _write_overlay_video(out_dir / "markers_overlay.mp4", frames, dets, recs, tracker.rig)
        results[method] = recs
        row = {"method": method, "frames/s": fps}
        for j, name in enumerate(LINKS):
            est = np.array([np.nan if r[f"{name}_abs_deg"] is None else r[f"{name}_abs_deg"] for r in recs])
            ok = np.isfinite(est)
            row[f"{name} mean error (deg)"] = float(np.mean(np.abs(est[ok] - truth[ok, j]))) if ok.any() else None
            row[f"{name} measured (%)"] = 100.0 * ok.mean()
        rows.append(row)
    # A 1 fps time-lapse: an independent pose every frame (what a folder of site photos looks like to the filter).
    lapse_rng = np.random.default_rng(7)
    lapse_truth = np.array([30.0, -60.0, -40.0]) + lapse_rng.uniform(-12, 12, (10, 3))
    tracker = MarkerTracker(rig_from_dict(rig_dict), "pnp")
    lapse = [tracker.process(Frame(i, float(i), render_marker_frame(scene, a, rng=lapse_rng).image))
             for i, a in enumerate(lapse_truth)]
    row = {"method": "pnp, 1 fps time-lapse", "frames/s": None}
    for j, name in enumerate(LINKS):
        est = np.array([np.nan if r[f"{name}_abs_deg"] is None else r[f"{name}_abs_deg"] for r in lapse])
        ok = np.isfinite(est)
        row[f"{name} mean error (deg)"] = float(np.mean(np.abs(est[ok] - lapse_truth[ok, j]))) if ok.any() else None
        row[f"{name} measured (%)"] = 100.0 * ok.mean()
    rows.append(row)
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.4), sharex=True)
    t = np.arange(len(frames)) / 30.0
    for j, (ax, name) in enumerate(zip(axes, LINKS, strict=True)):
        ax.plot(t, truth[:, j], "k-", lw=2.5, alpha=0.35, label="truth")
        for method, style in (("planar", "C1."), ("pnp", "C0.")):
            est = [np.nan if r[f"{name}_abs_deg"] is None else r[f"{name}_abs_deg"] for r in results[method]]
            ax.plot(t, est, style, ms=4, label=method)
        if name == "boom":
            ax.axvspan(25 / 30, 35 / 30, color="grey", alpha=0.15, label="tag 1 hidden")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=4)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Link inclinations, camera 20 deg off the arm's normal, 6 m, 1280x720", fontsize=10)
    save_figure(fig, out_dir / "markers_traces.png")
    small = cv2.resize(overlay, (800, 450), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(out_dir / "markers_overlay.png"), small, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    body = ("<p>A 2 s synthetic digging motion (boom, stick and bucket tag pairs, 6 in tags 1 m apart, 8 ms "
            "exposure with motion blur, sensor noise) seen from 6 m by a 1280x720 camera turned 20 deg off the arm's "
            "normal. The study's planar method carries the off-normal bias; pnp (IPPE poses, arm plane, "
            "level camera) does not. While boom tag 1 is hidden, the boom falls back to tag 0's own edges.</p>"
            + video_html("markers_overlay.mp4", "The pnp track at half speed: tags, their link axes and the angles",
                         poster="markers_overlay.png")
            + '<img src="markers_traces.png">' + table_html(rows, {
                "frames/s": "{:.1f}", **{f"{n} mean error (deg)": "{:.3f}" for n in LINKS},
                **{f"{n} measured (%)": "{:.0f}" for n in LINKS}}))
    pnp = rows[1]
    metrics = {"pnp_boom_err_deg": pnp["boom mean error (deg)"], "pnp_stick_err_deg": pnp["stick mean error (deg)"],
               "planar_boom_err_deg": rows[0]["boom mean error (deg)"], "pnp_fps": pnp["frames/s"],
               "timelapse_boom_measured_pct": rows[2]["boom measured (%)"],
               "timelapse_boom_err_deg": rows[2]["boom mean error (deg)"]}
    ok = all(v is not None for v in metrics.values()) and pnp["boom mean error (deg)"] < 0.5
    return Section("Marker arm monitoring", body, metrics, ok)
