#!/usr/bin/env bash
# The `synth_64` recipe end to end on a CPU (the model to ship once it reaches its target):
#   1. data: 32 training episodes (seed 21) and 4 held-out ones (seed 977), 120 frames, 96×72;
#   2. `train videogen --config configs/videogen/synth_64.toml` (resumes when interrupted);
#   3. each held-out episode generated whole (120 frames, chunks of 4 with 2 memory frames,
#      6 steps, sampling seed 1) with its true depth and with noisy depth, and the
#      copy-the-first-frame baseline; PSNR / SSIM over frames 1–119 of the three views (markdown);
#   4. with --ship: the EMA weights, prompt and resolved config copied into models/weights.
# Usage: bash scripts/videogen_synth64.sh [--ship]   (~70 min of training on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/r2e2r-target}"
cargo build --release --locked -p r2e2r-edit -p r2e2r-train --bin infer --bin train
BIN="$CARGO_TARGET_DIR/release"
RUN=runs/videogen/synth_64
EPS="9770001 9770002 9770003 9770004"
[ -d runs/vg13/train ] || "$BIN/infer" synth --out runs/vg13/train --episodes 32 --frames 120 --width 96 --height 72 --seed 21
[ -d runs/vg13/heldout ] || "$BIN/infer" synth --out runs/vg13/heldout --episodes 4 --frames 120 --width 96 --height 72 --seed 977
if [ ! -f "$RUN/model.bpk" ]; then
  if [ -d "$RUN/checkpoints" ]; then
    "$BIN/train" videogen --config configs/videogen/synth_64.toml --resume "$RUN"
  else
    "$BIN/train" videogen --config configs/videogen/synth_64.toml
  fi
fi
for depth in truth noisy; do
  [ -d "$RUN/heldout/$depth" ] || "$BIN/infer" videogen --run "$RUN" --root runs/vg13/heldout --task 9001 \
    --episode $EPS --depth "$depth" --seed 1 --out "$RUN/heldout/$depth"
done
[ -d "$RUN/heldout/copy" ] || "$BIN/infer" videogen --baseline first-frame --size 48 64 --root runs/vg13/heldout \
  --task 9001 --episode $EPS --out "$RUN/heldout/copy"
python3 - "$RUN/heldout" <<'PY'
import json, sys, glob
root = sys.argv[1]
print("| episode | PSNR dB (true depth) | SSIM | PSNR dB (noisy depth) | SSIM | first-frame copy PSNR | SSIM |")
print("|---|---|---|---|---|---|---|")
rows = {}
for kind in ["truth", "noisy", "copy"]:
    for p in sorted(glob.glob(f"{root}/{kind}/*/metrics.json")):
        rows.setdefault(p.split("/")[-2], {})[kind] = json.load(open(p))
for ep, r in sorted(rows.items()):
    print(f"| {ep} | " + " | ".join(f"{r[k]['psnr']:.2f} | {r[k]['ssim']:.4f}" for k in ["truth", "noisy", "copy"]) + " |")
mean = lambda k, f: sum(r[k][f] for r in rows.values()) / len(rows)
print("| **mean** | " + " | ".join(f"**{mean(k, 'psnr'):.2f}** | **{mean(k, 'ssim'):.4f}**" for k in ["truth", "noisy", "copy"]) + " |")
PY
if [ "${1:-}" = "--ship" ]; then
  W=models/weights/videogen_synth_64
  mkdir -p "$W"
  cp "$RUN/model.bpk" "$RUN/prompt.safetensors" "$RUN/config.resolved.toml" "$W/"
  echo "copied into $W (update its metrics.json and README.md with the table above)"
fi
