"""``sitepose ergo video``: pose per frame, scores, quality gate, overlay video, per-frame JSONL and the report."""

from __future__ import annotations

import html
import time
from pathlib import Path

import cv2
import numpy as np

from sitepose.core.skeleton import BONES
from sitepose.ergonomics.joint_angles import AngleThresholds, ErgoContext
from sitepose.ergonomics.quality import QualityGate
from sitepose.ergonomics.report import REBA_COLORS, describe_context, write_report
from sitepose.ergonomics.scoring import score_joints
from sitepose.io.limits import MIN_IMAGE_SIDE_PX, image_size_problem
from sitepose.io.results import JsonlWriter
from sitepose.io.video import LossTally, gap_record

__all__ = ["analyse_frames", "draw_overlay"]

#: Frames with a side under this are skipped with a recorded reason. The pose backend itself takes any size: the
#: aborts (exit 134) and segfaults the fuzz sweep of issue 16 saw on frames of about 96 px a side or less were OpenCV
#: 4.11's HOG corrupting its heap on images smaller than its 64 x 128 window, which the detector now skips.
MIN_POSE_SIDE_PX = MIN_IMAGE_SIDE_PX


def _bgr(hex_color: str) -> tuple[int, int, int]:
    h = hex_color.lstrip("#")
    return int(h[4:6], 16), int(h[2:4], 16), int(h[0:2], 16)


def draw_overlay(image: np.ndarray, people: list, records: list[dict]) -> np.ndarray:
    """The frame with each skeleton coloured by its REBA band, its scores, and "no person" when empty."""
    out = image.copy()
    if not people:
        cv2.putText(out, "no person", (12, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 255), 2, cv2.LINE_AA)
        return out
    for p, r in zip(people, records, strict=True):
        color = _bgr(REBA_COLORS[r["reba"]["action_level"]]) if r.get("reba") else (200, 200, 200)
        kp = p.keypoints_px
        for a, b in BONES:
            if np.isfinite(kp[[a, b]]).all():
                cv2.line(out, tuple(np.round(kp[a]).astype(int)), tuple(np.round(kp[b]).astype(int)), color, 3,
                         cv2.LINE_AA)
        for q in kp[np.isfinite(kp).all(1)]:
            cv2.circle(out, tuple(np.round(q).astype(int)), 3, (255, 255, 255), -1)
        x0, y0 = int(p.box_px[0]), int(max(p.box_px[1] - 8, 14))
        ok = (r.get("quality") or {}).get("ok", True)
        label = f"#{p.track_id} REBA {r['reba']['score']} RULA {r['rula']['score']}" + ("" if ok else " (untrusted)")
        cv2.putText(out, label, (x0, y0), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, label, (x0, y0), cv2.FONT_HERSHEY_SIMPLEX, 0.55, color, 1, cv2.LINE_AA)
    return out


def analyse_frames(frames, fps: float, out_dir: Path, backend, context: ErgoContext | None = None,
                   thresholds: AngleThresholds | None = None, gate: QualityGate | None = None,
                   overlay: bool = True, max_frames: int | None = None, progress=None) -> dict:
    """Run a backend over frames, score every person, write ``poses.jsonl``, ``overlay.mp4``, the report.

    Parameters
    ----------
    frames : iterable of :class:`sitepose.io.video.Frame`.
    fps : nominal frame rate, for the overlay video only; every time comes from each frame's ``t_s``.
    backend : callable image -> list of :class:`~sitepose.ergonomics.backends.base.PersonPose3D`.

    Returns
    -------
    summary dict (frames, scored poses, no-person frames, frames/s of the loop, paths).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    gate = gate or QualityGate()
    ctx = context or ErgoContext()
    writer_path = out_dir / "poses.jsonl"
    video = None
    records_all: list[dict] = []
    worst = (-1, None)
    n = 0
    skipped = 0
    lost = LossTally()
    t0 = time.perf_counter()
    times = []
    with JsonlWriter(writer_path, fsync=False) as w:
        for fr in frames:
            if max_frames is not None and n >= max_frames:
                break
            n += 1
            # the frame's own time (the container's presentation time for a video), never index / fps here
            base = {"frame": fr.index, "t_s": round(float(fr.t_s), 6), "clock": "stream"}
            times.append(float(fr.t_s))
            if lost.add(fr):
                if fr.gap is not None:  # frames lost to damage: the contract's gap record for the run
                    w.write(gap_record(fr))
                    n += fr.lost - 1
                    continue
                rec = {**base, "status": "unreadable frame", "reason": f"unreadable frame: {fr.error}",
                       "error": fr.error, "reba": None, "rula": None}
                w.write(rec)
                records_all.append(rec)
                continue
            # frames under MIN_POSE_SIDE_PX are skipped with the reason
            problem = image_size_problem(fr.image, MIN_POSE_SIDE_PX, "the pose backend")
            if problem:
                rec = {**base, "status": "skipped", "reason": f"skipped: {problem}", "reba": None, "rula": None}
                w.write(rec)
                records_all.append(rec)
                skipped += 1
                if progress is not None:
                    progress()
                continue
            people = backend(fr.image)
            recs = []
            for p in people:
                q = gate(p, fr.image.shape)
                # the joints as written to poses.jsonl (0.1 mm), so that `ergo score` on that file gives the same
                # scores; joints not seen stay NaN (null): not measured, scored as the worst case over them
                xyz = np.round(np.asarray(p.joints_m, float), 4)
                scored = score_joints(xyz[None], ctx, thresholds)
                rec = {**base, "person": p.track_id, "status": "ok", "reason": None, **scored.record(0)}
                q = gate.check_side(q, rec)
                rec = {**rec, "quality": q,
                       "box_px": [round(v, 1) for v in p.box_px],
                       "confidence": np.round(p.confidence, 3).tolist(),
                       "xyz_m": xyz.tolist()}
                recs.append(rec)
                if q["ok"] and rec["reba"]["score"] > worst[0]:
                    worst = (rec["reba"]["score"], None)
                    worst_frame = (fr.image, [p], [rec])
            if not people:
                recs = [{**base, "status": "no person", "reason": "no person found", "reba": None, "rula": None}]
            for r in recs:
                w.write(r)
            records_all.extend(recs)
            if overlay:
                img = draw_overlay(fr.image, people, recs if people else [])
                if video is None:
                    h, wd = img.shape[:2]
                    from sitepose.io.video_writer import VideoWriter  # H.264, renamed when complete

                    video = VideoWriter(out_dir / "overlay.mp4", fps=fps if fps > 0 else 10.0, frame_size=(wd, h))
                video.write(img)
            if progress is not None:
                progress()
    elapsed = time.perf_counter() - t0
    if video is not None:
        video.release()
    worst_path = None
    if worst[0] >= 0:
        worst_path = out_dir / "worst_frame.png"
        cv2.imwrite(str(worst_path), draw_overlay(*worst_frame))
    # time per frame from the frames' own times (variable frame rate phones), the nominal rate only as fallback
    steps = np.diff(times)
    steps = steps[np.isfinite(steps) & (steps > 0)]
    dt = float(np.median(steps)) if len(steps) else (1.0 / fps if fps > 0 else 1.0)
    scored = [r for r in records_all if r.get("reba")]
    span = f"{times[-1] - times[0]:.2f} s" if len(times) > 1 else "one frame"
    intro = (f"<p>{n} frames over {span} (median frame interval {dt * 1000:.1f} ms, from the frame timestamps). "
             f"Inputs not visible on video come from the task context: {html.escape(describe_context(ctx))}.</p>")
    page = write_report(out_dir, records_all, dt, "Worker ergonomics report", worst_path, intro,
                        csv_name="poses.csv", video_name="overlay.mp4" if video is not None else None)
    return {"frames": n, "scored_poses": len(scored),
            "no_person_frames": sum(1 for r in records_all if r.get("status") == "no person"),
            "trusted_poses": sum(1 for r in scored if r["quality"]["ok"]),
            "people": sorted({r["person"] for r in scored}), "loop_fps": n / elapsed if elapsed > 0 else 0.0,
            "jsonl": str(writer_path), "report": str(page), "lost": lost.to_dict(), "lost_summary": lost.summary(),
            "skipped_frames": skipped,
            "overlay": str(out_dir / "overlay.mp4") if overlay else None}
