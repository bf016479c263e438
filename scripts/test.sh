#!/usr/bin/env bash
# Runs every test of the workspace (unit, integration, fixture parity). `.ci/run` calls this.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/deps.sh
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/r2e2r-target}"
export R2E_PYTHON="${R2E_PYTHON:-${R2E_PY_VENV:-$HOME/.cache/r2e2r-py}/bin/python}"
export R2E_FIXTURES="${R2E_FIXTURES:-$(cd .. && pwd)/shared/fixtures}"
cargo test --workspace --locked
