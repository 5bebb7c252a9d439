#!/usr/bin/env bash
# Train the bundled checkpoint (models/tinyio/tinyio_demo.pt) on real phone walks from the previous, simulator-only
# one: two fine-tuning stages on real walks + simulated sequences, then the speed gain, then a fine-tune with the
# robust augmentations and the extra simulated carries (swinging hand, running) and the speed gain again
# (docs/training.md). About 75 min on 2 CPU cores for stages 1-3, about 60 more for stages 4-5. Needs the real walks (INDOOR, default ../shared/data/indoor-location-2020)
# and, for stage 1's simulated data, simulator v3 as it was at commit bd3eca6 (the simulator is now v4).
# Usage: bash scripts/train_real.sh [WORKDIR]
set -euo pipefail
work="${1:-bundled-run}"
D="${INDOOR:-../shared/data/indoor-location-2020}/site1"
mkdir -p "$work"
git show bd3eca6:models/tinyio/tinyio_demo.pt > "$work/sim_only.pt"   # the previous bundled checkpoint
# stage 0: simulator v3's train/val splits, from the commit that still has it
if [ ! -d "$work/sim-v3-train" ]; then
  git worktree add -f "$work/v3" bd3eca6 >/dev/null
  (cd "$work/v3" && PYTHONPATH=.:runtime python -m tinyio_export simulate --out "../sim-v3-train" --sequences 24 --minutes 4 \
     --seed 1000 && PYTHONPATH=.:runtime python -m tinyio_export simulate --out "../sim-v3-val" --sequences 3 --minutes 3 --seed 2000)
  git worktree remove --force "$work/v3"
fi
tinyio-export simulate --out "$work/sim-v4-train" --sequences 24 --minutes 4 --seed 1000 --force
tinyio-export simulate --out "$work/sim-v4-val" --sequences 3 --minutes 3 --seed 2000 --force
# stage 1: real floors B1-F3 + simulator v3, validated on the held-out floor F4 (never trained on)
tinyio-export train --data "$D/B1" --data "$D/F1" --data "$D/F2" --data "$D/F3" --data "$work/sim-v3-train" \
  --val-data "$D/F4" --val-data "$work/sim-v3-val" --init "$work/sim_only.pt" --out "$work/stage1.pt" \
  --epochs 8 --max-batches 300 --lr 5e-4 --step 20 --patience 2 --seed 0 --threads 1 --force
# stage 2: the same real floors + simulator v4 and v3 (every placement the bundled synthetic split has)
tinyio-export train --data "$D/B1" --data "$D/F1" --data "$D/F2" --data "$D/F3" --data "$work/sim-v4-train" \
  --data "$work/sim-v3-train" --val-data "$D/F4" --val-data "$work/sim-v4-val" --init "$work/stage1.pt" \
  --out "$work/stage2.pt" --epochs 3 --max-batches 250 --lr 2e-4 --step 20 --patience 2 --seed 0 --threads 1 --force
# stage 3: one output gain on the training floors' waypoint distances (docs/training.md)
tinyio-export calibrate-speed "$work/stage2.pt" --data "$D/B1" --data "$D/F1" --data "$D/F2" --data "$D/F3" \
  --out "$work/tinyio_real.pt" --step 20 --force
# stage 4: --augment robust (dynamic-acceleration scaling, time warp, tilt, sensor errors) on the same real floors,
# simulator v4 and the extra carries (swinging hand, running), validated on F4 and both simulated validation sets
tinyio-export simulate --out "$work/sim-x-train" --sequences 24 --minutes 4 --seed 1100 \
  --placements hand,pocket,bag,swing --gaits walk,run --force
tinyio-export simulate --out "$work/sim-x-val" --sequences 8 --minutes 2 --seed 2100 \
  --placements hand,pocket,bag,swing --gaits walk,run --force
tinyio-export train --data "$D/B1" --data "$D/F1" --data "$D/F2" --data "$D/F3" --data "$work/sim-v4-train" \
  --data "$work/sim-x-train" --val-data "$D/F4" --val-data "$work/sim-v4-val" --val-data "$work/sim-x-val" \
  --init "$work/tinyio_real.pt" --out "$work/stage4.pt" --epochs 8 --max-batches 250 --lr 5e-4 --step 20 \
  --patience 1 --seed 0 --threads 1 --augment robust --force
# stage 5: the speed gain again, on the training floors
tinyio-export calibrate-speed "$work/stage4.pt" --data "$D/B1" --data "$D/F1" --data "$D/F2" --data "$D/F3" \
  --out "$work/tinyio_robust.pt" --step 20 --force
tinyio-export evaluate "$work/tinyio_robust.pt" --data "$D/F4" --baseline pdr
tinyio-export evaluate "$work/tinyio_robust.pt"
