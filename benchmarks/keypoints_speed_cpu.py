"""Speed of the full 2D + 3D pipeline (shipped model, onnxruntime, one thread, plain fit) per image size, measured
as this process's CPU time per frame (time.process_time): on a CPU shared with other jobs the wall-clock rate
measures the contention, while one thread's CPU time is what the frame costs one core. Also the wall time.

Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/keypoints_speed_cpu.py DIR [DIR ...] --out OUT.json
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import torch

from _cli import bench_args
from sitepose.core.camera import PinholeCamera
from sitepose.core.transforms import RigidTransform
from sitepose.io.machines import load_machine
from sitepose.io.results import write_json_atomic
from sitepose.keypoints.dataset import load_coco
from sitepose.keypoints.modelfile import load_model
from sitepose.keypoints.predict import Predictor


def main(path: Path, folders: list[Path]) -> None:
    torch.set_num_threads(1)
    pred = Predictor(load_model(None))
    out = {}
    for d in folders:
        recs = load_coco(d)[:12]
        imgs = [cv2.imread(str(r.path)) for r in recs]
        g = load_machine(recs[0].annotations[0].machine)
        pred.predict(imgs[0])                                    # warm-up
        cpu, wall, cpu2d = [], [], []
        for r, img in zip(recs, imgs, strict=True):
            cam = PinholeCamera.from_dict(r.camera)
            wfc = RigidTransform.from_matrix(r.world_from_camera, "world", "camera")
            c0, w0 = time.process_time(), time.perf_counter()
            pred.predict(img)
            cpu2d.append(time.process_time() - c0)
            c0, w0 = time.process_time(), time.perf_counter()
            pred.predict(img, cam, wfc, g)
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - w0)
        out[Path(d).name] = {"size_px": [recs[0].width_px, recs[0].height_px], "images": len(recs),
                             "cpu_hz_2d": float(1 / np.mean(cpu2d)), "cpu_hz_2d3d": float(1 / np.mean(cpu)),
                             "wall_hz_2d3d": float(1 / np.mean(wall))}
        print(Path(d).name, out[Path(d).name])
    write_json_atomic(path, {"threads": 1, "backend": "onnxruntime", "note": "cpu_hz: 1 / CPU seconds of this "
                                "process per frame (one thread); wall_hz under the load of other jobs", "sets": out})


if __name__ == "__main__":
    _a = bench_args(__doc__, None, ("folders", Path, None, "rendered image sets (`sitepose synth images`)", "+"))
    main(_a.out, _a.folders)
