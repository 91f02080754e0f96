"""False machines on images without one: empty synthetic sites and random-noise images.

Every model given is run on the same images (the first is the baseline): annotated folders of empty sites
(`sitepose synth images --machines 0`) and ``--noise N`` random-noise images (uniform, Gaussian, smooth blobs;
`sitepose.keypoints.dataset.noise_image`, seed 0). Reported per set: false machines per image and the share of
images with any, at the model's own detector threshold; and each model's ratio to the baseline.

Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/keypoints_negatives.py --model OLD.pt --model wide \
        D/test_empty_site D/test_empty_lab   (writes benchmarks/results/keypoints_negatives.json)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from sitepose.io.results import write_json_atomic
from sitepose.keypoints.dataset import load_coco, noise_image
from sitepose.keypoints.modelfile import load_model
from sitepose.keypoints.predict import Predictor


def false_machines(predictor: Predictor, images) -> dict:
    n = np.array([len(predictor.predict(img, fit=False)) for img in images])
    return {"images": len(n), "false_per_image": float(n.mean()), "images_with_false": float((n > 0).mean())}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path, help="COCO folders of images without a machine")
    ap.add_argument("--model", action="append", required=True, help="model file or shipped name (first: baseline)")
    ap.add_argument("--noise", type=int, default=200, help="random-noise images")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "keypoints_negatives.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    sets = {}
    for folder in args.folders:
        recs = load_coco(folder)
        if any(r.annotations for r in recs):
            sys.exit(f"error: {folder}: holds annotated machines; give folders of empty sites")
        sets[folder.name] = [cv2.imread(str(r.path), cv2.IMREAD_COLOR) for r in recs]
    rng = np.random.default_rng(0)
    sets["noise"] = [noise_image(256, rng) for _ in range(args.noise)]
    models = {}
    for name in args.model:
        pred = Predictor(load_model(name))
        models[name] = {"det_threshold": pred.det_threshold,
                        **{s: false_machines(pred, imgs) for s, imgs in sets.items()}}
        print(name, {s: round(v["false_per_image"], 3) for s, v in models[name].items() if isinstance(v, dict)})
    base = models[args.model[0]]
    for m in models.values():
        m["ratio_to_baseline"] = {s: (m[s]["false_per_image"] / base[s]["false_per_image"]
                                      if base[s]["false_per_image"] else None) for s in sets}
    result = {"baseline": args.model[0], "sets": {s: len(v) for s, v in sets.items()}, "models": models}
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
