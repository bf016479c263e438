#!/usr/bin/env bash
# A single-node Slurm cluster in a folder, for the tests and for trying the sbatch scripts on one
# machine: munged with its own key and socket, slurmctld and slurmd with a generated slurm.conf
# (this host as the one node, its CPUs and memory as `slurmd -C` reports them, one partition).
# Runs as root (the daemons' user) and needs Debian's slurm-wlm and munge
# (`bash scripts/deps.sh --slurm`).
#
#   bash scripts/slurm/local_cluster.sh start DIR   start, wait until the node is idle, print
#                                                    `export SLURM_CONF=DIR/slurm.conf`
#   bash scripts/slurm/local_cluster.sh stop DIR    stop the daemons started in DIR
#
# The ports are taken from R2E_SLURM_PORT (slurmctld; slurmd uses the next one), default 16817.
set -euo pipefail
cmd="${1:-}"
dir="${2:-}"
[ -n "$cmd" ] && [ -n "$dir" ] || { echo "usage: local_cluster.sh start|stop DIR" >&2; exit 2; }

stop() {
  local p
  for p in slurmd slurmctld munged; do
    if [ -f "$dir/$p.pid" ]; then
      kill "$(cat "$dir/$p.pid")" 2>/dev/null || true
    fi
  done
  sleep 1
  for p in slurmd slurmctld munged; do
    if [ -f "$dir/$p.pid" ]; then
      kill -9 "$(cat "$dir/$p.pid")" 2>/dev/null || true
      rm -f "$dir/$p.pid"
    fi
  done
}

if [ "$cmd" = stop ]; then
  stop
  exit 0
fi
[ "$cmd" = start ] || { echo "local_cluster.sh: unknown command $cmd (start, stop)" >&2; exit 2; }
for b in munged slurmctld slurmd sbatch squeue scontrol; do
  command -v "$b" >/dev/null || { echo "local_cluster.sh: $b not found: run bash scripts/deps.sh --slurm" >&2; exit 1; }
done
[ "$(id -u)" -eq 0 ] || { echo "local_cluster.sh: the daemons run as root here (run as root)" >&2; exit 1; }
mkdir -p "$dir"/{state,spool,munge}
dir="$(cd "$dir" && pwd)"
chmod 700 "$dir/munge"
port="${R2E_SLURM_PORT:-16817}"
host="$(hostname -s)"

# munge: a fresh key, its own socket (the system's one may not exist or belong to another key).
dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$dir/munge/munge.key"
munged --force --key-file="$dir/munge/munge.key" --socket="$dir/munge/munge.sock" \
  --pid-file="$dir/munged.pid" --log-file="$dir/munge/munged.log" --seed-file="$dir/munge/munged.seed"

node="$(slurmd -C | head -n1 | sed 's/ UpTime.*//')"
cat > "$dir/slurm.conf" <<CONF
ClusterName=r2e2r-local
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$port
SlurmdPort=$((port + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$dir/munge/munge.sock
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MinJobAge=3600
$node NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
CONF
export SLURM_CONF="$dir/slurm.conf"
slurmctld -i -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF" -N "$host"
for _ in $(seq 1 60); do
  state="$(sinfo -h -N -o '%T' 2>/dev/null | head -n1 || true)"
  if [ "$state" = idle ]; then
    echo "export SLURM_CONF=$SLURM_CONF"
    exit 0
  fi
  sleep 1
done
echo "local_cluster.sh: the node did not become idle in 60 s (state: ${state:-none}); logs in $dir" >&2
tail -n 20 "$dir/slurmctld.log" "$dir/slurmd.log" >&2 || true
stop
exit 1
