#!/usr/bin/env bash
# The README's video-model study on the synthetic world: train the tiny pixel-space model with
# all conditions and with each ablation (same seed, steps and data), then generate the held-out
# episodes from their first frame with true and with noisy conditions and score PSNR / SSIM.
# Usage: bash scripts/videogen_study.sh [steps]   (CPU, ~11 min per run at 400 steps; an
# interrupted run resumes from its last checkpoint)
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/r2e2r-target}"
STEPS="${1:-400}"
BIN="$CARGO_TARGET_DIR/release"
OUT=runs/vgstudy
[ -d runs/vgs ] || "$BIN/infer" synth --out runs/vgs --episodes 8 --frames 120 --width 96 --height 72 --seed 11
declare -A SETS=(
  [full]=""
  [no_depth]="--set conditions.depth=false"
  [no_canny]="--set conditions.canny=false"
  [no_action]="--set conditions.traj=false"
  [no_rays]="--set conditions.rays=false"
  [no_dropout]="--set conditions.depth_dropout=0 --set conditions.canny_dropout=0 --set conditions.all_dropout=0"
)
for run in full no_depth no_canny no_action no_rays no_dropout; do
  [ -f "$OUT/$run/model.bpk" ] && continue
  RESUME=""
  [ -d "$OUT/$run/checkpoints" ] && RESUME="--resume $OUT/$run"
  # shellcheck disable=SC2086
  "$BIN/train" videogen --config configs/videogen/synth_tiny.toml $RESUME --set run.out_dir=$OUT --set run.name=$run \
    --set run.steps=$STEPS --set run.eval_every=0 --set run.checkpoint_every=100 ${SETS[$run]}
done
