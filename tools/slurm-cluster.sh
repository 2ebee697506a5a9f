#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, for the cluster test (tests/test_slurm.py):
#   tools/slurm-cluster.sh start DIR   munged, slurmctld and slurmd with DIR/slurm.conf
#   tools/slurm-cluster.sh stop DIR    stops them
# Needs root and Debian's slurm-wlm and munge (tools/setup-system.sh). Everything the cluster
# writes (state, spool, logs) stays under DIR. Its slurm.conf is also installed as
# /etc/slurm/slurm.conf (removed again by stop): the job-step plugin drops SLURM_CONF from the
# environment of the steps it starts, so they must find the config in the default place. A
# slurm.conf there that this script did not write is never touched: start refuses instead.
# Accounting is off: the profile's jobs are tracked with squeue (the test sets MinJobAge so that
# finished jobs stay visible long enough).
set -euo pipefail
action=${1:?usage: slurm-cluster.sh start|stop DIR}
dir=$(realpath -m "${2:?usage: slurm-cluster.sh start|stop DIR}")

marker="# tdcr-mdn test cluster"
system_conf=/etc/slurm/slurm.conf

stop() {
  if [ -f "$system_conf" ] && head -1 "$system_conf" | grep -qx "$marker"; then
    rm -f "$system_conf"
  fi
  for daemon in slurmd slurmctld; do
    if [ -f "$dir/$daemon.pid" ]; then
      kill "$(cat "$dir/$daemon.pid")" 2>/dev/null || true
    fi
  done
  if [ -f "$dir/munged.pid" ]; then kill "$(cat "$dir/munged.pid")" 2>/dev/null || true; fi
  sleep 1
}

if [ "$action" = stop ]; then stop; exit 0; fi
[ "$action" = start ] || { echo "slurm-cluster: unknown action $action" >&2; exit 2; }
[ "$(id -u)" -eq 0 ] || { echo "slurm-cluster: needs root" >&2; exit 1; }
for tool in munged slurmctld slurmd sinfo; do
  command -v "$tool" >/dev/null || { echo "slurm-cluster: $tool missing (tools/setup-system.sh)" >&2; exit 1; }
done

if [ -f "$system_conf" ] && ! head -1 "$system_conf" | grep -qx "$marker"; then
  echo "slurm-cluster: $system_conf exists and is not ours; not starting a test cluster" >&2
  exit 1
fi
mkdir -p "$dir"/{state,spool,munge}
chmod 700 "$dir/munge"
host=$(hostname -s)
cpus=$(nproc)
memory=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
cat > "$dir/slurm.conf" <<CONF
$marker
ClusterName=tdcr-test
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
MinJobAge=3600
SlurmctldPort=$(( 26817 + RANDOM % 1000 ))
SlurmdPort=$(( 27817 + RANDOM % 1000 ))
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
NodeName=$host CPUs=$cpus RealMemory=$memory State=UNKNOWN
PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF=$dir/slurm.conf
mkdir -p "$(dirname "$system_conf")"
cp "$dir/slurm.conf" "$system_conf"

munged --force --socket="$dir/munge/munge.socket" --pid-file="$dir/munged.pid" \
  --log-file="$dir/munged.log" --seed-file="$dir/munge/seed"
# the SLURM daemons and commands find munge's socket through its default path
mkdir -p /run/munge
ln -sf "$dir/munge/munge.socket" /run/munge/munge.socket.2
slurmctld -f "$dir/slurm.conf"
slurmd -f "$dir/slurm.conf"
for _ in $(seq 60); do
  if sinfo -h -o %T 2>/dev/null | grep -q idle; then
    echo "slurm-cluster: up ($host, $cpus CPUs, $memory MB; SLURM_CONF=$dir/slurm.conf)"
    exit 0
  fi
  sleep 1
done
echo "slurm-cluster: the node did not come up; logs in $dir" >&2
sinfo >&2 || true
tail -20 "$dir/slurmctld.log" "$dir/slurmd.log" >&2 || true
stop
exit 1
