#!/usr/bin/env bash
# The fixture parity tests of VGGT, the multi-view DiT (and its embeddings), the Wan VAE and the
# flow-matching sampler on burn's `wgpu` backend — the same tests and tolerances as on flex
# (`r2e2r_tests::B` is `models::backend::Inner`, here Wgpu). On a machine without a GPU they run
# on Mesa's lavapipe (Vulkan on the CPU), installed by `scripts/deps.sh --vulkan`; `.ci/run`
# calls this, so the wgpu code path is tested code.
#
#   bash scripts/wgpu_parity.sh            lavapipe (VK_ICD_FILENAMES pinned to it)
#   R2E_WGPU_ANY=1 bash scripts/wgpu_parity.sh   whatever adapter wgpu picks (a real GPU)
#
# The first use of each shape on wgpu spends time on shader compilation and autotune
# (docs/backends.md). Builds in the same target folder as scripts/test.sh (`target/` unless
# CARGO_TARGET_DIR says otherwise); a cold wgpu build of these tests is ~45 CPU-minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/deps.sh --vulkan
export R2E_FIXTURES="${R2E_FIXTURES:-$(cd .. && pwd)/shared/fixtures}"
# The tests refuse to run on another backend than this one (tests/lib.rs `device`).
export R2E_EXPECT_BACKEND=wgpu
# The Vulkan loader warns on every device start without a runtime folder.
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
  XDG_RUNTIME_DIR="$(mktemp -d)"
  export XDG_RUNTIME_DIR
fi
if [ -z "${R2E_WGPU_ANY:-}" ]; then
  icd=$(compgen -G "/usr/share/vulkan/icd.d/lvp_icd*.json" | head -n1)
  [ -n "$icd" ] || { echo "wgpu_parity.sh: no lavapipe ICD under /usr/share/vulkan/icd.d" >&2; exit 1; }
  export VK_ICD_FILENAMES="$icd"
fi
exec cargo test --release --locked -p r2e2r-tests --features wgpu \
  --test parity_vggt --test parity_cosmos_mv --test parity_cosmos_embed --test parity_wan_vae --test parity_flow_match \
  -- --test-threads=1 "$@"
