#!/usr/bin/env bash
# Train the keypoint network (default config `wide`, or CONFIG=paper) and the pose detector at full size on one
# GPU within one 10-minute device run, and write the model file and its training record to $OUT.
#
#   OUT=/path/to/out [CONFIG=wide|paper] [MINUTES=8] [N_SITE=3000] [STEPS=12000] bash benchmarks/train_gpu.sh
#   (CPU smoke test: DEVICE=cpu CONFIG=tiny N_SITE=6 STEPS=2 DET_STEPS=2 LIFT_SAMPLES=500 MINUTES=4)
#
# Nothing is downloaded: the training images are rendered here by `sitepose synth images` (all CPU cores), the
# networks train on CUDA (`--device cuda`) under a time budget split between them, and every part is checkpointed
# (OUT/model.<part>.ckpt), so a run cut short continues with `RESUME=1` and the same settings. Prints the
# training record (steps, seconds, final loss) at the end. Needs torch with CUDA and the sitepose dependencies in
# the Python given by PYTHON (default: python3).
set -euo pipefail
: "${OUT:?set OUT to the output folder}"
PY=${PYTHON:-python3}
CONFIG=${CONFIG:-wide}
MINUTES=${MINUTES:-8}
N_SITE=${N_SITE:-3000}
JOBS=${JOBS:-$(nproc)}
export PYTHONPATH="$(cd "$(dirname "$0")/.." && pwd)/src${PYTHONPATH:+:$PYTHONPATH}"
mkdir -p "$OUT"
D=${DATA:-$OUT/data}
sp() { "$PY" -c 'import sys; from sitepose.cli.main import app; sys.argv[0] = "sitepose"; app()' "$@"; }
DEVICE=${DEVICE:-cuda}
STEPS=${STEPS:-12000}
DET_STEPS=${DET_STEPS:-6000}
case "$DEVICE" in cuda*) "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'error: no CUDA device')";; esac
t0=$(date +%s)
[ -f "$D/site/annotations.json" ]  || sp synth images --n "$N_SITE" --out "$D/site" --style site --seed 0 --jobs "$JOBS"
[ -f "$D/lab/annotations.json" ]   || sp synth images --n $((N_SITE / 3)) --out "$D/lab" --style lab --seed 1 --jobs "$JOBS"
[ -f "$D/multi/annotations.json" ] || sp synth images --n $((N_SITE / 3)) --out "$D/multi" --style site \
    --machines 2-3 --seed 5 --jobs "$JOBS"
left=$(( MINUTES * 60 - ($(date +%s) - t0) ))
[ "$left" -gt 60 ] || { echo "error: rendering left ${left} s of the budget" >&2; exit 1; }
RES=()
[ "${RESUME:-0}" = 1 ] && RES=(--resume)
# What is left, less 90 s for the lifting network (CPU), is split between the two networks; each stops at its
# step count (the cosine schedule's length) or its share of the time, whichever comes first.
sp keypoints train --data "$D/site" --data "$D/lab" --data "$D/multi" --out "$OUT/model.pt" --config "$CONFIG" \
    --parts keypoints,detector,lifting --steps "$STEPS" --detector-steps "$DET_STEPS" --batch "${BATCH:-64}" \
    --lr 1e-3 --time-budget-s $(( (left - 90) / 2 )) --device "$DEVICE" --threads 4 \
    --lifting-samples "${LIFT_SAMPLES:-60000}" "${RES[@]}"
"$PY" - "$OUT/model.pt" <<'PYEOF'
import json, sys
from sitepose.keypoints.modelfile import load_model
m = load_model(sys.argv[1])
rec = {p: {k: v for k, v in r.items() if k in ("steps", "seconds", "samples", "final_loss", "batch", "lr")}
       for p, r in m.meta["train"].items()}
print(json.dumps(rec, indent=1))
json.dump(m.meta["train"], open(sys.argv[1].replace(".pt", ".train.json"), "w"), indent=1, default=str)
PYEOF
echo "total $(( $(date +%s) - t0 )) s; weights: $OUT/model.pt"
