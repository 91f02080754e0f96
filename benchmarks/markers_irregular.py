"""Marker stage on footage it was not tuned on: irregular motion, real photographs, speed beside the bare detector.

1. Irregular motion (an independent random pose every frame, 30 fps timestamps) on scenes of the independent
   generator ``tests/marker_world.py`` (1280x720, 6 m): normal view with ``planar``, 20 deg off-normal with
   intrinsics and ``pnp``. Per link: the share of frames with a top-level value, its mean and worst error.
2. Real photographs with known poses (tests/data/apriltag_rotation: one tag turned on a stand by -70..70 deg,
   intrinsics given): per-tag rotation error against the turntable, sitepose beside pupil-apriltags' own
   ``estimate_tag_pose``, and the rate of wrong planar solutions (an error over 10 deg).
2b. The official AprilTag photographs (tests/data/apriltag: tag36h11 tags on cubes on flat ground), with a stated
   camera matrix (they carry none): sitepose's per-tag pose (IPPE + LM on its corners) beside pupil-apriltags'
   own ``estimate_tag_pose``. No pose truth comes with them, so this is agreement and reprojection, not error.
3. Speed at 1280x720 on one core, an independent pose every frame: the bare detector call and
   ``MarkerTracker.process`` end to end (as shipped, and with every frame a plain full-frame scan; planar and pnp),
   interleaved frame by frame, best of 3.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/markers_irregular.py``. Writes
benchmarks/results/markers_irregular.json.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np

ROOT = Path(__file__).parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import marker_world as mw  # noqa: E402
from _cli import bench_args  # noqa: E402
from sitepose.core.camera import PinholeCamera  # noqa: E402
from sitepose.io.results import write_json_atomic  # noqa: E402
from sitepose.io.video import Frame  # noqa: E402
from sitepose.markers.angles import tag_pose_candidates  # noqa: E402
from sitepose.markers.detect import DetectorConfig, TagDetector, read_luma_apriltag  # noqa: E402
from sitepose.markers.rig import rig_from_dict  # noqa: E402
from sitepose.markers.track import MarkerTracker  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "markers_irregular.json"
PHOTOS = ROOT / "tests" / "data" / "apriltag"
N_IRREGULAR = 100
N_SPEED = 30
REPEATS = 3
# The photos carry no EXIF; a 799 px wide frame from a long lens. Stated, used by both methods alike.
PHOTO_F_PX = 1600.0
PHOTO_TAG_M = 0.05


def irregular(off_normal_deg: float, method: str, seed: int) -> dict:
    world = mw.make_world(off_normal_deg, seed=seed)
    poses = mw.random_poses(world, N_IRREGULAR, seed + 100)
    tracker = MarkerTracker(rig_from_dict(world.rig()), method)
    err = {n: [] for n in mw.LINKS}
    statuses = {n: {} for n in mw.LINKS}
    for i, a in enumerate(poses):
        img, _ = mw.render(world, a, seed * 1000 + i)
        rec = tracker.process(Frame(i, i / 30.0, img))
        for k, n in enumerate(mw.LINKS):
            v = rec[f"{n}_abs_deg"]
            statuses[n][rec[f"{n}_status"]] = statuses[n].get(rec[f"{n}_status"], 0) + 1
            err[n].append(np.inf if v is None else abs(v - a[k]))
    out = {"off_normal_deg": off_normal_deg, "method": method, "frames": N_IRREGULAR, "distance_m": 6.0,
           "resolution": "1280x720", "status_counts": statuses}
    for n, e in err.items():
        e = np.array(e)
        ok = np.isfinite(e)
        out[n] = {"reported": float(ok.mean()), "mean_err_deg": float(e[ok].mean()),
                  "max_err_deg": float(e[ok].max()), "p95_err_deg": float(np.percentile(e[ok], 95))}
    out["min_reported"] = min(out[n]["reported"] for n in mw.LINKS)
    out["worst_mean_err_deg"] = max(out[n]["mean_err_deg"] for n in mw.LINKS)
    out["max_err_deg"] = max(out[n]["max_err_deg"] for n in mw.LINKS)
    return out


def photos() -> dict:
    """Side by side on the official photos, same camera matrix: sitepose's per-tag pose and pupil-apriltags'.

    No pose truth comes with the photos, so this records agreement, not error: per tag found by both, the angle
    between the two methods' tag normals, whether they took the same IPPE solution (within 10 deg), and each
    method's corner reprojection RMS (px) of its own pose on its own corners.
    """
    det = TagDetector(DetectorConfig(quad_decimate=1.0, refine_edges=True, min_decision_margin=0.0, max_hamming=2))
    # pupil-apriltags through sitepose's wrapper (it loads the libraries in a safe order and detaches the tag
    # families before the detector is freed, two bugs of pupil-apriltags 1.0.4); its own pose call below.
    pupil = TagDetector(DetectorConfig(backend="pupil", quad_decimate=1.0, min_decision_margin=0.0, max_hamming=2))
    pdet = pupil._impl._det
    angles, ours_rep, pupil_rep, rows = [], [], [], []
    obj = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float) * PHOTO_TAG_M / 2
    for path in sorted(PHOTOS.glob("*.jpg")):
        luma = read_luma_apriltag(path)
        h, w = luma.shape
        cam = PinholeCamera(PHOTO_F_PX, PHOTO_F_PX, (w - 1) / 2, (h - 1) / 2, w, h)
        ours = [(d.center_px, tag_pose_candidates(d.corners_px, cam, PHOTO_TAG_M)) for d in det.detect(luma)]
        matched = 0
        for d in pdet.detect(luma, estimate_tag_pose=True, camera_params=(cam.fx, cam.fy, cam.cx + 0.5,
                                                                          cam.cy + 0.5), tag_size=PHOTO_TAG_M):
            centre = np.asarray(d.center) - 0.5
            mine = [c for ctr, c in ours if c and np.linalg.norm(ctr - centre) < 2.0]
            if not mine:
                continue
            matched += 1
            rot = np.asarray(d.pose_R)
            angles.append(float(np.degrees(np.arccos(np.clip(mine[0][0].normal @ rot[:, 2], -1, 1)))))
            ours_rep.append(mine[0][0].reproj_px)
            proj = cv2.projectPoints(obj, cv2.Rodrigues(rot)[0], np.asarray(d.pose_t, float), cam.K, None)[0]
            pupil_rep.append(float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - (np.asarray(d.corners) - 0.5)) ** 2,
                                                          axis=1)))))
        rows.append({"image": path.name, "tags_matched": matched})
    a = np.array(angles)
    return {"camera_f_px": PHOTO_F_PX, "images": rows, "tags": len(a),
            "normal_angle_deg": {"median": float(np.median(a)), "max": float(a.max())},
            "same_solution_rate": float((a < 10).mean()),
            "reproj_rms_px": {"sitepose": float(np.mean(ours_rep)), "pupil_apriltags": float(np.mean(pupil_rep))}}


def rotation_photos() -> dict:
    """Real photographs of one tag turned by known angles (tests/data/apriltag_rotation): per-tag rotation error
    against the turntable, sitepose (IPPE, and IPPE + LM as shipped) beside pupil-apriltags' own pose."""
    import apriltag_rotation as ar

    cam = ar.camera()
    det = TagDetector(DetectorConfig(quad_decimate=1.0))
    pupil = TagDetector(DetectorConfig(backend="pupil", quad_decimate=1.0))
    pdet = pupil._impl._det
    angles, rots = [], {"sitepose_ippe_lm": [], "sitepose_ippe": [], "pupil_apriltags": []}
    for a, gray in ar.photos():
        (d,) = [x for x in det.detect(gray) if x.tag_id == ar.TAG_ID]
        rots["sitepose_ippe_lm"].append(tag_pose_candidates(d.corners_px, cam, ar.TAG_SIZE_M, refine=True)[0].rotation)
        rots["sitepose_ippe"].append(tag_pose_candidates(d.corners_px, cam, ar.TAG_SIZE_M)[0].rotation)
        (p,) = [x for x in pdet.detect(gray, estimate_tag_pose=True, tag_size=ar.TAG_SIZE_M,
                                       camera_params=(cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5))
                if x.tag_id == ar.TAG_ID]
        rots["pupil_apriltags"].append(np.asarray(p.pose_R))
        angles.append(a)
    out = {"photos": len(angles), "turn_deg": angles, "source": "lib-dt-apriltags test_files (rotation set), cropped"}
    for name, r in rots.items():
        e = ar.turntable_errors_deg(np.array(r), np.array(angles))
        out[name] = {"rotation_err_deg": [round(float(v), 3) for v in e], "mean_deg": float(e.mean()),
                     "median_deg": float(np.median(e)), "max_deg": float(e.max()),
                     "wrong_solution_rate": float((e > ar.WRONG_SOLUTION_DEG).mean())}
    return out


def speed() -> dict:
    """Bare detector call against ``MarkerTracker.process`` end to end on the same independent-pose frames.

    ``planar``/``pnp``: the tracker as shipped (its windows and its blurred-search full scans; on independent poses
    every frame is a full scan); ``*_plain``: every frame a plain full-frame scan (``roi_tracking: false``), the
    figure before the blurred search.
    """
    cv2.setNumThreads(1)
    world = mw.make_world(0.0, seed=21)
    poses = mw.random_poses(world, N_SPEED, 22)
    images = [mw.render(world, a, i)[0] for i, a in enumerate(poses)]
    grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images]
    # Wall time and this thread's CPU time (time.thread_time) of each call: on a shared, loaded machine the CPU
    # time is what one dedicated core would take; both are kept.
    raw_t, raw_c = np.full(N_SPEED, np.inf), np.full(N_SPEED, np.inf)
    runs = {"planar": ("planar", True), "pnp": ("pnp", True), "planar_plain": ("planar", False),
            "pnp_plain": ("pnp", False)}
    e2e = {m: np.full(N_SPEED, np.inf) for m in runs}
    e2e_c = {m: np.full(N_SPEED, np.inf) for m in runs}
    for _ in range(REPEATS):
        trackers = {m: MarkerTracker(rig_from_dict({**world.rig(), "detector": {"roi_tracking": roi}}), method)
                    for m, (method, roi) in runs.items()}
        det = trackers["planar"].detector
        for i, (im, g) in enumerate(zip(images, grays, strict=True)):
            t0, c0 = time.perf_counter(), time.thread_time()
            det.detect_raw(g)
            raw_t[i] = min(raw_t[i], time.perf_counter() - t0)
            raw_c[i] = min(raw_c[i], time.thread_time() - c0)
            for m, tr in trackers.items():
                t0, c0 = time.perf_counter(), time.thread_time()
                tr.process(Frame(i, i / 30, im))
                e2e[m][i] = min(e2e[m][i], time.perf_counter() - t0)
                e2e_c[m][i] = min(e2e_c[m][i], time.thread_time() - c0)
    raw, raw_cpu = float(raw_t.mean()), float(raw_c.mean())
    out = {"resolution": "1280x720", "frames": N_SPEED, "motion": "an independent random pose every frame",
           "raw_detector_ms": 1e3 * raw, "raw_detector_fps": 1 / raw, "raw_detector_cpu_ms": 1e3 * raw_cpu,
           "plain_scans": {m: tr.roi.plain_scans for m, tr in trackers.items()},
           "full_scans": {m: tr.roi.full_scans for m, tr in trackers.items()}}
    for m, v in e2e.items():
        out[f"{m}_ms"] = 1e3 * float(v.mean())
        out[f"{m}_fps"] = 1 / float(v.mean())
        out[f"{m}_ratio_to_raw"] = float(v.mean()) / raw
        out[f"{m}_cpu_ms"] = 1e3 * float(e2e_c[m].mean())
        out[f"{m}_cpu_fps"] = 1 / float(e2e_c[m].mean())
        out[f"{m}_cpu_ratio_to_raw"] = float(e2e_c[m].mean()) / raw_cpu
    return out


def main() -> int:
    t0 = time.perf_counter()
    res = {"irregular": {"normal_6m_planar": irregular(0.0, "planar", 1), "off20_6m_pnp": irregular(20.0, "pnp", 2)},
           "photos": photos(), "rotation_photos": rotation_photos(), "speed": speed(), "cpu": os.cpu_count(),
           "load_avg_1min": os.getloadavg()[0]}
    ir, ph, sp, rp = res["irregular"], res["photos"], res["speed"], res["rotation_photos"]
    res["bars"] = {
        "planar_normal_reported>=0.98": ir["normal_6m_planar"]["min_reported"],
        "planar_normal_mean_err_deg<=0.2": ir["normal_6m_planar"]["worst_mean_err_deg"],
        "planar_normal_max_err_deg<=5": ir["normal_6m_planar"]["max_err_deg"],
        "pnp_off20_reported>=0.98": ir["off20_6m_pnp"]["min_reported"],
        "pnp_off20_mean_err_deg<=0.5": ir["off20_6m_pnp"]["worst_mean_err_deg"],
        "pnp_off20_max_err_deg<=5": ir["off20_6m_pnp"]["max_err_deg"],
        "real_photos_known_turns_wrong_solution_rate==0": rp["sitepose_ippe_lm"]["wrong_solution_rate"],
        "real_photos_known_turns_rotation_err_mean_deg_sitepose": rp["sitepose_ippe_lm"]["mean_deg"],
        "real_photos_known_turns_rotation_err_mean_deg_pupil (sitepose <= this)": rp["pupil_apriltags"]["mean_deg"],
        "real_photos_known_turns_rotation_err_mean_deg_sitepose_without_lm":
            rp["sitepose_ippe"]["mean_deg"],
        "photos_same_solution_as_pupil": ph["same_solution_rate"],
        "photos_reproj_rms_px_sitepose": ph["reproj_rms_px"]["sitepose"],
        "photos_reproj_rms_px_pupil": ph["reproj_rms_px"]["pupil_apriltags"],
        "fps_1280x720_planar_end_to_end>=30 (cpu time, one core)": sp["planar_cpu_fps"],
        "fps_1280x720_pnp_end_to_end>=30 (cpu time, one core)": sp["pnp_cpu_fps"],
        "fps_1280x720_planar_end_to_end (wall, shared machine)": sp["planar_fps"],
        "overhead_planar_vs_raw<=1.15 (cpu)": sp["planar_cpu_ratio_to_raw"],
        "overhead_pnp_vs_raw<=1.15 (cpu)": sp["pnp_cpu_ratio_to_raw"],
        "overhead_planar_vs_raw<=1.15 (wall)": sp["planar_ratio_to_raw"],
        "overhead_pnp_vs_raw<=1.15 (wall)": sp["pnp_ratio_to_raw"],
        "fps_1280x720_planar_plain_full_scans (cpu)": sp["planar_plain_cpu_fps"],
        "overhead_planar_plain_vs_raw (cpu)": sp["planar_plain_cpu_ratio_to_raw"],
    }
    res["seconds"] = time.perf_counter() - t0
    write_json_atomic(OUT, res)
    for k, v in res["bars"].items():
        print(f"bar {k}: {v:.4g}")
    print(f"wrote {OUT} in {res['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    OUT = bench_args(__doc__, OUT).out
    sys.exit(main())
