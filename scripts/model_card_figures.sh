#!/usr/bin/env bash
# Recompute every figure of models/tinyio/README.md from scratch: simulate the data, train TinyIO and
# R-ResNet exactly as the demo checkpoint was trained, and evaluate both beside the zero-velocity baseline.
# Usage: bash scripts/model_card_figures.sh [WORKDIR]   (about 80 min on 2 CPU cores; EVAL_ONLY=1 skips training)
set -euo pipefail
work="${1:-model-card-run}"
mkdir -p "$work"
tinyio-export simulate --out "$work/train"   --sequences 24 --minutes 4 --seed 1000 --force
tinyio-export simulate --out "$work/val"     --sequences 3  --minutes 3 --seed 2000 --force
tinyio-export simulate --out "$work/heldout" --sequences 4  --minutes 3 --seed 3000 --force
if [ -z "${EVAL_ONLY:-}" ]; then
  for arch in tinyio r-resnet; do
    tinyio-export train --arch "$arch" --data "$work/train" --val-data "$work/val" --out "$work/$arch.pt" \
      --epochs 12 --max-batches 200 --lr 1e-3 --step 20 --patience 2 --seed 0 --force
  done
  tinyio_ckpt="$work/tinyio.pt"
else
  tinyio_ckpt=models/tinyio/tinyio_demo.pt
fi
tinyio-export evaluate "$tinyio_ckpt" --data "$work/heldout"
[ -f "$work/r-resnet.pt" ] && tinyio-export evaluate "$work/r-resnet.pt" --data "$work/heldout"
tinyio-export evaluate --baseline zero-velocity --data "$work/heldout"
