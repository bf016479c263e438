#!/usr/bin/env bash
# Runs every test of the workspace (unit, integration, fixture parity). `.ci/run` calls this.
# Tests build in the release profile, in the same target folder as the README's first command
# (`cargo run --release`, `target/` unless CARGO_TARGET_DIR says otherwise), so after that command
# only the test targets compile.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/deps.sh --lerobot --slurm
export R2E_LEROBOT3_PYTHON="${R2E_LEROBOT3_PYTHON:-${R2E_LEROBOT3_VENV:-$HOME/.cache/r2e2r-lerobot3}/bin/python}"
export R2E_LEROBOT2_PYTHON="${R2E_LEROBOT2_PYTHON:-${R2E_LEROBOT2_VENV:-$HOME/.cache/r2e2r-lerobot2}/bin/python}"
export R2E_PYTHON="${R2E_PYTHON:-${R2E_PY_VENV:-$HOME/.cache/r2e2r-py}/bin/python}"
export R2E_FIXTURES="${R2E_FIXTURES:-$(cd .. && pwd)/shared/fixtures}"
# Encoder libraries print banners to stderr, outside the test harness's capture: errors only.
export SVT_LOG="${SVT_LOG:-1}"
cargo test --workspace --locked --release
