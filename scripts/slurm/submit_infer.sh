#!/usr/bin/env bash
# Submit sharded generation: a job array of N `infer run --shard i/N` tasks and a merge job that
# starts when every task has succeeded (--dependency=afterok:<array>). Prints the two job ids.
#
#   bash scripts/slurm/submit_infer.sh N CONFIG OUT [infer run arguments…]
#
# SBATCH_* variables and R2E_SBATCH_ARGS (e.g. "--partition=gpu --gpus-per-task=1") reach both
# sbatch calls; R2E_INFER names the infer binary (default: the one on PATH, as an absolute path).
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: submit_infer.sh N CONFIG OUT [infer run arguments…]" >&2; exit 2; }
n="$1" config="$2" out="$3"
shift 3
[[ "$n" =~ ^[1-9][0-9]*$ ]] || { echo "submit_infer.sh: N must be a positive integer, not $n" >&2; exit 2; }
here="$(cd "$(dirname "$0")" && pwd)"
infer="${R2E_INFER:-$(command -v infer || true)}"
[ -x "$infer" ] || { echo "submit_infer.sh: no infer binary (set R2E_INFER or put infer on PATH)" >&2; exit 1; }
mkdir -p "$out"
out="$(cd "$out" && pwd)"
config="$(cd "$(dirname "$config")" && pwd)/$(basename "$config")"
export R2E_CONFIG="$config" R2E_OUT="$out" R2E_SHARDS="$n" R2E_INFER="$infer"
# shellcheck disable=SC2086
array=$(sbatch --parsable ${R2E_SBATCH_ARGS:-} --array="0-$((n - 1))" --export=ALL --chdir="$out" \
  "$here/infer_array.sbatch" "$@")
array="${array%%;*}"
# shellcheck disable=SC2086
merge=$(sbatch --parsable ${R2E_SBATCH_ARGS:-} --dependency="afterok:$array" --kill-on-invalid-dep=yes \
  --export=ALL --chdir="$out" "$here/infer_merge.sbatch")
echo "$array ${merge%%;*}"
