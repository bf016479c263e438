#!/usr/bin/env bash
# For a machine with an NVIDIA GPU: per GPU backend (cuda, wgpu on the GPU's Vulkan driver,
# tch on libtorch-CUDA), the fixture parity tests of VGGT, the multi-view DiT and its
# embeddings, the Wan VAE and the flow-matching sampler (the same tests and tolerances as on
# flex), then `train bench --what vggt` and `--what dit`, with the PyTorch twins on CUDA side by
# side when a torch Python is given. Ends with one line per backend and check; exits non-zero
# when any check failed or a backend asked for could not run (tch without --torch).
#
#   bash scripts/gpu_check.sh --torch ~/venvs/torch29/bin/python          all three backends
#   bash scripts/gpu_check.sh --backends cuda,wgpu --no-bench            parity only
#
# Needs: the NVIDIA driver (nvidia-smi); for `cuda` the CUDA toolkit's runtime libraries
# (burn-cuda compiles its kernels with NVRTC at run time); for `wgpu` a Vulkan driver (the
# NVIDIA one comes with the driver); for `tch` and the PyTorch columns a venv with torch 2.9.0
# built for CUDA (burn-tch 0.21 links only that version), given with --torch.
# Environment it sets: R2E_DEVICE=cuda (tch and cuda on GPU 0; `models::backend::device`),
# R2E_TORCH_DEVICE=cuda (the twins' tensors on the GPU, timed with torch.cuda.synchronize).
# Logs: ${R2E_GPU_CHECK_LOGS:-target/gpu_check}/<backend>-<check>.log.
set -uo pipefail
cd "$(dirname "$0")/.."
backends="cuda,wgpu,tch"
torch=""
bench=1
while [ $# -gt 0 ]; do
  case "$1" in
    --backends) backends="$2"; shift 2 ;;
    --torch) torch="$2"; shift 2 ;;
    --no-bench) bench=0; shift ;;
    *) echo "gpu_check.sh: unknown option $1 (--backends LIST, --torch PYTHON, --no-bench)" >&2; exit 2 ;;
  esac
done
if ! command -v nvidia-smi >/dev/null || ! nvidia-smi -L >/dev/null 2>&1; then
  echo "gpu_check.sh: no NVIDIA GPU here (nvidia-smi missing or failing); on a CPU machine the wgpu" \
    "path is checked by scripts/wgpu_parity.sh (lavapipe)" >&2
  exit 1
fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
export R2E_FIXTURES="${R2E_FIXTURES:-$(cd .. && pwd)/shared/fixtures}"
export R2E_DEVICE=cuda R2E_TORCH_DEVICE=cuda
unset VK_ICD_FILENAMES
logs="${R2E_GPU_CHECK_LOGS:-target/gpu_check}"
mkdir -p "$logs"
tests=(--test parity_vggt --test parity_cosmos_mv --test parity_cosmos_embed --test parity_wan_vae --test parity_flow_match)
summary=()

# `check NAME BACKEND CMD…`: run, log, and remember pass/fail.
check() {
  local name="$1" b="$2"
  shift 2
  echo "== $b: $name ($logs/$b-$name.log)"
  if "$@" 2>&1 | tee "$logs/$b-$name.log"; then summary+=("$b $name: pass"); else summary+=("$b $name: FAIL"); fi
}

for b in ${backends//,/ }; do
  case "$b" in
    cuda | wgpu) ;;
    tch)
      [ -n "$torch" ] || { summary+=("tch: NOT RUN (give --torch, a torch 2.9.0 CUDA venv's python)"); continue; }
      venv="$(cd "$(dirname "$torch")/.." && pwd)"
      export VIRTUAL_ENV="$venv" LIBTORCH_USE_PYTORCH=1
      export LD_LIBRARY_PATH="$("$torch" -c 'import torch, os; print(os.path.join(os.path.dirname(torch.__file__), "lib"))'):${LD_LIBRARY_PATH:-}"
      "$torch" -c 'import torch; assert torch.cuda.is_available(), "torch sees no GPU"' ||
        { summary+=("tch: NOT RUN ($torch has no CUDA)"); continue; } ;;
    *) echo "gpu_check.sh: unknown backend $b (cuda, wgpu, tch)" >&2; exit 2 ;;
  esac
  check parity "$b" env R2E_EXPECT_BACKEND="$b" cargo test --release --locked -p r2e2r-tests --features "$b" "${tests[@]}" -- --test-threads=1
  if [ "$bench" -eq 1 ]; then
    for what in vggt dit; do
      check "bench-$what" "$b" cargo run --release --locked -p r2e2r-train --no-default-features --features "$b" \
        --bin train -- bench --what "$what" ${torch:+--torch "$torch"}
    done
  fi
done
echo
printf '%s\n' "${summary[@]}"
# A backend asked for and not run fails the check as a failed test does.
! printf '%s\n' "${summary[@]}" | grep -q -e FAIL -e "NOT RUN"
