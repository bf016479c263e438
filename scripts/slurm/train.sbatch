#!/usr/bin/env bash
#SBATCH --job-name=r2e2r-train
#SBATCH --output=r2e2r-train_%j.log
# Training across processes under Slurm: one rank per task (`srun`), torchrun's variables from
# Slurm's — WORLD_SIZE = SLURM_NTASKS, RANK = SLURM_PROCID, MASTER_ADDR = the job's first node,
# MASTER_PORT = 20000 + job id mod 20000 unless set — and, on GPU nodes, the task's GPU
# (cuda:0 under Slurm's GPU binding, else cuda:<SLURM_LOCALID>). The arguments are `train`'s:
#
#   sbatch --nodes=2 --ntasks-per-node=8 --gpus-per-task=1 scripts/slurm/train.sbatch \
#       videogen --config configs/videogen/r2e2r_2b.toml
#
# Every rank must see the run folder (a shared file system): rank 0 writes it, all resume from
# it. R2E_TRAIN names the train binary (default: on PATH); R2E_DIST_TIMEOUT bounds each wait.
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: sbatch train.sbatch recon|videogen --config FILE [train arguments…]" >&2; exit 2; }
first="$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n1)"
export WORLD_SIZE="$SLURM_NTASKS"
export MASTER_ADDR="${MASTER_ADDR:-$first}"
export MASTER_PORT="${MASTER_PORT:-$((20000 + SLURM_JOB_ID % 20000))}"
echo "r2e2r: $WORLD_SIZE ranks, rank 0 at $MASTER_ADDR:$MASTER_PORT" >&2
srun --kill-on-bad-exit=1 bash -c '
  export RANK="$SLURM_PROCID"
  if [ -z "${R2E_DEVICE:-}" ] && command -v nvidia-smi >/dev/null && nvidia-smi -L >/dev/null 2>&1; then
    if [ -n "${CUDA_VISIBLE_DEVICES:-}" ]; then export R2E_DEVICE=cuda:0; else export R2E_DEVICE="cuda:$SLURM_LOCALID"; fi
  fi
  exec "${R2E_TRAIN:-train}" "$@"' bash "$@"
