#!/usr/bin/env bash
# Second half of the README's video-model study: every run of scripts/videogen_study.sh
# generates the two held-out synthetic episodes (110007, 110008: the last two, never trained on)
# from their first frame, with the true conditions and with noisy depth (σ = 2 mm + 0.5 %, 2 %
# holes; Canny recomputed from it), and the PSNR / SSIM table is printed (markdown).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/r2e2r-target}"
BIN="$CARGO_TARGET_DIR/release"
OUT=runs/vgstudy
for run in full no_depth no_canny no_action no_rays no_dropout; do
  for depth in truth noisy; do
    d="$OUT/eval/$run/$depth"
    "$BIN/infer" videogen --run "$OUT/$run" --root runs/vgs --task 9001 --episode 110007 110008 \
      --depth "$depth" --seed 1 --out "$d" >/dev/null 2>&1
  done
done
echo "| run | PSNR dB (true conditions) | SSIM | PSNR dB (noisy depth) | SSIM |"
echo "|---|---|---|---|---|"
for run in full no_depth no_canny no_action no_rays no_dropout; do
  row="| $run |"
  for depth in truth noisy; do
    row="$row $(python3 - "$OUT/eval/$run/$depth" <<'PY'
import json, sys, glob
m = [json.load(open(p)) for p in sorted(glob.glob(sys.argv[1] + "/*/metrics.json"))]
print(f"{sum(x['psnr'] for x in m) / len(m):.2f} | {sum(x['ssim'] for x in m) / len(m):.4f} |", end="")
PY
)"
  done
  echo "$row"
done
