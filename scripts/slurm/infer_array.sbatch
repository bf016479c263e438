#!/usr/bin/env bash
#SBATCH --job-name=r2e2r-infer
#SBATCH --output=r2e2r-infer_%A_%a.log
#SBATCH --cpus-per-task=1
# One shard of `infer run` per task of a job array: task i of n writes $R2E_OUT/shard_<i>
# (`infer run --shard i/n`); `infer_merge.sbatch`, submitted with --dependency=afterok on the
# array, joins them. Submit both with `scripts/slurm/submit_infer.sh`.
#
#   R2E_CONFIG  the infer config (required)          R2E_OUT  the output folder (required)
#   R2E_SHARDS  n (default: the array's task count)  R2E_INFER  the infer binary (default: on PATH)
#   arguments   passed to `infer run` (e.g. --set edit.demos_per_source=100)
#
# GPUs: with Slurm's GPU binding (--gpus-per-task / --gres, CUDA_VISIBLE_DEVICES set to the
# task's GPU) the task uses cuda:0; a task that sees all of its node's GPUs takes the one of its
# SLURM_LOCALID. R2E_DEVICE, when set, wins. A task that is requeued or resubmitted resumes its
# shard (`--resume`): finished demos are kept.
set -euo pipefail
i="${SLURM_ARRAY_TASK_ID:?infer_array.sbatch runs as a job array (sbatch --array=0-<n-1>)}"
n="${R2E_SHARDS:-${SLURM_ARRAY_TASK_COUNT:?}}"
: "${R2E_CONFIG:?set R2E_CONFIG to the infer config}" "${R2E_OUT:?set R2E_OUT to the output folder}"
if [ -z "${R2E_DEVICE:-}" ] && command -v nvidia-smi >/dev/null && nvidia-smi -L >/dev/null 2>&1; then
  if [ -n "${CUDA_VISIBLE_DEVICES:-}" ]; then export R2E_DEVICE=cuda:0; else export R2E_DEVICE="cuda:${SLURM_LOCALID:-0}"; fi
fi
out="$R2E_OUT/shard_$i"
resume=()
[ -f "$out/shard.json" ] && resume=(--resume)
echo "r2e2r: shard $i/$n on $(hostname) into $out ${R2E_DEVICE:+(device $R2E_DEVICE)}" >&2
exec "${R2E_INFER:-infer}" run --config "$R2E_CONFIG" --out "$out" --shard "$i/$n" "${resume[@]}" "$@"
