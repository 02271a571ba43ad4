#!/usr/bin/env bash
# One prepared GPU session for the device tool (docs/performance.md, "On a GPU"): the CUDA tests, the
# training step at 416x128 (fp32 and bf16; the shipped model's recipe and the SC-SfMLearner-style one),
# then the shipped recipe trained from random initialisation at 416x128 for TRAIN_SECONDS on a freshly
# rendered world and evaluated on its test drive. Everything it measures lands in $OUT.
#
#   bash tools/gpu_check.sh                     # on the GPU machine, from the repository root
#   DEVICE=cpu SIZE=32x96 TRAIN_SECONDS=90 FRAMES=12 WORKERS=1 bash tools/gpu_check.sh   # smoke test here
#
# Each phase has its own time limit (together under 9.5 minutes, inside one device call), so one that
# hangs still leaves the others' results.
set -uo pipefail
OUT=${OUT:-gpu_check_out}
DEVICE=${DEVICE:-cuda}
SIZE=${SIZE:-128x416}              # HxW
TRAIN_SECONDS=${TRAIN_SECONDS:-200}
FRAMES=${FRAMES:-80}               # frames per world scene
WORKERS=${WORKERS:-6}              # data-loader workers of the training run
H=${SIZE%x*}; W=${SIZE#*x}
AMP=bf16; [ "$DEVICE" = cpu ] && AMP=none
mkdir -p "$OUT"
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
WORK=$(mktemp -d)
log() { echo "[gpu_check $(date -u +%H:%M:%S)] $*" | tee -a "$OUT/phases.txt"; }
mg() { python -m mgdepth.cli "$@"; }
RECIPE="rec_valid_mask=max_error pose_encoder=resnet18 photometric_space=normalized loss_resolution=full"

log "machine"
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null
  python -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, 'gpu', torch.cuda.is_available() and torch.cuda.get_device_name())"
} 2>&1 | tee "$OUT/machine.txt"

log "cuda tests"
timeout 120 python -m pytest -m cuda tests/test_cuda.py -p no:cacheprovider -q -rs 2>&1 | tail -25 | tee "$OUT/tests.txt"

log "training step at ${H}x${W}"
timeout 90 python benchmarks/bench_train_step.py --device "$DEVICE" --encoders resnet18 \
  --sizes "${H}x${W}" --amp none $AMP --steps 10 \
  --presets "bmp@${RECIPE// /,}" sc-sfmlearner --json "$OUT/bench_train_step.json" 2>&1 | tail -15

log "world at ${H}x${W}"
timeout 90 python -m mgdepth.cli prepare world --out "$WORK/world" --height "$H" --width "$W" \
  --train-scenes 8 --val-scenes 1 --test-scenes 1 --frames-per-scene "$FRAMES" --seed 0 --no-progress \
  2>&1 | tail -2

log "train the shipped recipe from scratch for ${TRAIN_SECONDS}s"
# SIGTERM after TRAIN_SECONDS: the run saves 'last' and stops (docs/training.md, Signals).
timeout -s TERM "$TRAIN_SECONDS" python -m mgdepth.cli train --config bmp --data "$WORK/world" \
  --out "$WORK/run" --no-progress $RECIPE depth_encoder=resnet18 height="$H" width="$W" batch_size=4 \
  max_disparity=100 init_disparity=1.0 amp=$AMP channels_last=true epochs=1000 epoch_size=250 \
  val_batches=8 val_draw=fixed checkpoint_every=250 num_workers="$WORKERS" seed=0 device="$DEVICE" 2>&1 | tail -4
cp "$WORK/run/metrics.jsonl" "$OUT/train_metrics.jsonl" 2>/dev/null
cp "$WORK/run/command.txt" "$OUT/train_command.txt" 2>/dev/null

log "evaluate its best checkpoint on the test drive"
timeout 60 python -m mgdepth.cli eval-depth --checkpoint "$WORK/run" --data "$WORK/world" --protocol generic \
  --json "$OUT/eval_depth.json" 2>&1 | tail -12 | tee "$OUT/eval_depth.txt"
log "done"
