#!/usr/bin/env bash
# The README's condition study on the synthetic world, with the shipped recipe
# (configs/videogen/synth_64.toml): train with all conditions and with each ablation (same
# data, steps and seeds; the ablated condition is zero in training and in generation), for each
# training seed; then every held-out episode (seed 977, never trained on) generated whole with
# true and with noisy depth. Prints mean PSNR / SSIM with 95 % intervals over (seed, episode).
# Usage: bash scripts/videogen_study.sh [steps] [seeds…]   (default 1600 steps, seeds 42 43 44;
# ~65 min per run at 1600 steps on 2 cores; interrupted runs resume from their checkpoints)
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/r2e2r-target}"
STEPS="${1:-1600}"
shift || true
SEEDS="${*:-42 43 44}"
cargo build --release --locked -p r2e2r-edit -p r2e2r-train --bin infer --bin train
BIN="$CARGO_TARGET_DIR/release"
OUT=runs/vgstudy64
EPS="9770001 9770002 9770003 9770004"
[ -d runs/vg13/train ] || "$BIN/infer" synth --out runs/vg13/train --episodes 32 --frames 120 --width 96 --height 72 --seed 21
[ -d runs/vg13/heldout ] || "$BIN/infer" synth --out runs/vg13/heldout --episodes 4 --frames 120 --width 96 --height 72 --seed 977
declare -A SETS=(
  [full]=""
  [no_depth]="--set conditions.depth=false"
  [no_canny]="--set conditions.canny=false"
  [no_action]="--set conditions.traj=false"
  [no_rays]="--set conditions.rays=false"
  [no_dropout]="--set conditions.depth_dropout=0 --set conditions.canny_dropout=0 --set conditions.all_dropout=0"
)
RUNS="full no_depth no_canny no_action no_rays no_dropout"
for seed in $SEEDS; do
  for run in $RUNS; do
    d="$OUT/${run}_s$seed"
    if [ ! -f "$d/model.bpk" ]; then
      RESUME=""
      [ -d "$d/checkpoints" ] && RESUME="--resume $d"
      # shellcheck disable=SC2086
      "$BIN/train" videogen --config configs/videogen/synth_64.toml $RESUME --set run.out_dir=$OUT \
        --set run.name=${run}_s$seed --set run.seed=$seed --set run.steps=$STEPS --set run.eval_every=0 ${SETS[$run]}
    fi
    for depth in truth noisy; do
      [ -d "$d/heldout/$depth" ] || "$BIN/infer" videogen --run "$d" --root runs/vg13/heldout --task 9001 \
        --episode $EPS --depth "$depth" --seed 1 --out "$d/heldout/$depth" >/dev/null 2>&1
    done
  done
done
python3 - "$OUT" $RUNS <<'PY'
import json, sys, glob, statistics as st
out, runs = sys.argv[1], sys.argv[2:]
def ci(v):
    m = st.mean(v)
    if len(v) < 2:
        return f"{m:.2f}"
    # 95 % t-interval over (seed, episode) units (t ≈ 2.0 for the 11–30 units here).
    h = 2.0 * st.stdev(v) / len(v) ** 0.5
    return f"{m:.2f} ± {h:.2f}"
print("| run | PSNR dB (true depth) | SSIM | PSNR dB (noisy depth) | SSIM |")
print("|---|---|---|---|---|")
for r in runs:
    row = f"| {r} |"
    for depth in ["truth", "noisy"]:
        m = [json.load(open(p)) for p in sorted(glob.glob(f"{out}/{r}_s*/heldout/{depth}/*/metrics.json"))]
        row += f" {ci([x['psnr'] for x in m])} | {ci([x['ssim'] * 100 for x in m])} % |"
    print(row)
PY
