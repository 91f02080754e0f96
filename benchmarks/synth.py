"""Benchmark of ``sitepose synth images``: images per second at 256x256, one and two processes.

Baseline: pyrender alone drawing the same scenes (one colour+depth pass, no segmentation pass, annotation, effects
or file writing), one process, measured in the same run. Writes benchmarks/results/synth.json.
Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/synth.py``
"""

from __future__ import annotations

import json
import multiprocessing
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from _cli import bench_args
from sitepose.io.results import write_json_atomic
from sitepose.synthetic.images import SynthOptions, sample_scene, write_dataset
from sitepose.synthetic.render import SceneRenderer

OUT = Path(__file__).parent / "results" / "synth.json"


def _cpu_s() -> float:
    """CPU seconds of this process and its reaped children (the pool's workers once it has closed)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _dataset_rate(n: int, jobs: int, opts: SynthOptions) -> dict:
    stamps: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        c0 = _cpu_s()
        t0 = time.perf_counter()
        path = write_dataset(tmp, n, opts, seed=0, workers=jobs,
                             on_progress=lambda k: stamps.append(time.perf_counter()))
        total = time.perf_counter() - t0
        cpu = _cpu_s() - c0
        n_ann = len(json.loads(path.read_text())["annotations"])
    # steady state: from the 10th image done to the last, excluding process start-up and first mesh uploads
    steady = (n - 10) / (stamps[-1] - stamps[9])
    return {"n": n, "jobs": jobs, "total_s": round(total, 2), "images_per_s_total": round(n / total, 2),
            "images_per_s_steady": round(steady, 2), "annotations": n_ann,
            "cpu_s_per_image": round(cpu / n, 4),
            # what the CPU work allows on this machine's cores when nothing else runs on them
            "images_per_s_cpu_bound": round(multiprocessing.cpu_count() * n / cpu, 2)}


def _baseline_rate(n: int, opts: SynthOptions) -> float:
    renderer = SceneRenderer(opts.width_px, opts.height_px)
    scenes = [sample_scene(opts, np.random.default_rng([0, i])) for i in range(n)]
    for s in scenes[:5]:
        renderer.render(s.parts(), s.camera, s.world_from_camera, s.lighting, segmentation=False)
    t0 = time.perf_counter()
    for s in scenes:
        renderer.render(s.parts(), s.camera, s.world_from_camera, s.lighting, segmentation=False)
    rate = n / (time.perf_counter() - t0)
    renderer.close()
    return rate


def main() -> None:
    site = SynthOptions()
    results = {"machine_cores": multiprocessing.cpu_count(), "size_px": [256, 256],
               "note": "machine shared with other jobs while measured: pessimistic",
               "load_average_1min_at_start": os.getloadavg()[0]}
    results["baseline_pyrender_one_pass_images_per_s"] = round(_baseline_rate(150, site), 2)
    results["site_jobs1"] = _dataset_rate(150, 1, site)
    results["site_jobs2"] = _dataset_rate(400, 2, site)
    results["lab_jobs2"] = _dataset_rate(200, 2, SynthOptions(style="lab"))
    results["site_3machines_jobs2"] = _dataset_rate(200, 2, SynthOptions(machines=(3, 3)))
    base = results["baseline_pyrender_one_pass_images_per_s"]
    results["ratio_site_jobs2_steady_to_baseline"] = round(results["site_jobs2"]["images_per_s_steady"] / base, 2)
    results["minutes_for_3000_site_images_jobs2"] = round(3000 / results["site_jobs2"]["images_per_s_total"] / 60, 2)
    results["bar_images_per_s"] = 10.0
    results["bar_met_measured_wall"] = results["site_jobs2"]["images_per_s_total"] >= 10.0
    results["bar_met_cpu_bound"] = results["site_jobs2"]["images_per_s_cpu_bound"] >= 10.0
    results["load_average_1min_at_end"] = os.getloadavg()[0]
    write_json_atomic(OUT, results)
    for k, v in results.items():
        print(f"{k}: {v}")


if __name__ == "__main__":
    OUT = bench_args(__doc__, OUT).out
    main()
