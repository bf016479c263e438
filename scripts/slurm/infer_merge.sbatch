#!/usr/bin/env bash
#SBATCH --job-name=r2e2r-merge
#SBATCH --output=r2e2r-merge_%j.log
#SBATCH --cpus-per-task=1
# Join the shards $R2E_OUT/shard_0 … shard_<n-1> of `infer_array.sbatch` into $R2E_OUT/merged
# (`infer merge`: every file checked against its SHA-256, the LeRobot datasets rebuilt in global
# order). Submitted by `submit_infer.sh` with --dependency=afterok on the array.
#
#   R2E_OUT, R2E_SHARDS (n), R2E_INFER as for infer_array.sbatch; R2E_MERGED (default $R2E_OUT/merged)
set -euo pipefail
: "${R2E_OUT:?set R2E_OUT}" "${R2E_SHARDS:?set R2E_SHARDS to the number of shards}"
parts=()
for ((k = 0; k < R2E_SHARDS; k++)); do parts+=("$R2E_OUT/shard_$k"); done
exec "${R2E_INFER:-infer}" merge --parts "${parts[@]}" --out "${R2E_MERGED:-$R2E_OUT/merged}"
