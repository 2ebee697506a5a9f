#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, for the cluster test (tests/test_slurm.py):
#   tools/slurm-cluster.sh start DIR   munged, MariaDB, slurmdbd, slurmctld and slurmd with
#                                      DIR/slurm.conf
#   tools/slurm-cluster.sh stop DIR    stops them
# Needs root and Debian's slurm-wlm, slurmdbd, munge and mariadb-server (tools/setup-system.sh).
# Everything the cluster writes (state, spool, database, logs) stays under DIR. Its slurm.conf
# is also installed as /etc/slurm/slurm.conf (removed again by stop): the job-step plugin drops
# SLURM_CONF from the environment of the steps it starts, so they must find the config in the
# default place. A slurm.conf there that this script did not write is never touched: start
# refuses instead.
# Accounting is on, as on a real cluster, so that the profile runs as shipped: the executor
# plugin follows jobs with sacct and checks the account with sacctmgr. slurmdbd stores it in a
# MariaDB server of its own (data, socket and logs under DIR, TCP on 127.0.0.1 only); the
# cluster has one account, tdcr-test, that root may charge.
set -euo pipefail
action=${1:?usage: slurm-cluster.sh start|stop DIR}
dir=$(realpath -m "${2:?usage: slurm-cluster.sh start|stop DIR}")

marker="# tdcr-mdn test cluster"
system_conf=/etc/slurm/slurm.conf

stop() {
  if [ -f "$system_conf" ] && head -1 "$system_conf" | grep -qx "$marker"; then
    rm -f "$system_conf"
  fi
  for daemon in slurmd slurmctld slurmdbd mariadb munged; do
    if [ -f "$dir/$daemon.pid" ]; then
      kill "$(cat "$dir/$daemon.pid")" 2>/dev/null || true
      sleep 0.5
    fi
  done
  sleep 1
}

# wait up to $1 seconds for a command to succeed
wait_for() {
  local seconds=$1
  shift
  for _ in $(seq "$seconds"); do
    if "$@" >/dev/null 2>&1; then return 0; fi
    sleep 1
  done
  return 1
}

fail() {
  echo "slurm-cluster: $1; logs in $dir" >&2
  tail -20 "$dir"/*.log >&2 || true
  stop
  exit 1
}

if [ "$action" = stop ]; then stop; exit 0; fi
[ "$action" = start ] || { echo "slurm-cluster: unknown action $action" >&2; exit 2; }
[ "$(id -u)" -eq 0 ] || { echo "slurm-cluster: needs root" >&2; exit 1; }
for tool in munged slurmctld slurmd slurmdbd sinfo sacctmgr mariadbd mariadb-install-db; do
  command -v "$tool" >/dev/null || { echo "slurm-cluster: $tool missing (tools/setup-system.sh)" >&2; exit 1; }
done

if [ -f "$system_conf" ] && ! head -1 "$system_conf" | grep -qx "$marker"; then
  echo "slurm-cluster: $system_conf exists and is not ours; not starting a test cluster" >&2
  exit 1
fi
mkdir -p "$dir"/{state,spool,munge,mysql}
chmod 700 "$dir/munge"
host=$(hostname -s)
cpus=$(nproc)
memory=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
db_port=$(( 28817 + RANDOM % 1000 ))
dbd_port=$(( 29817 + RANDOM % 1000 ))
db_password=$(head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \n')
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
SlurmctldPort=$(( 26817 + RANDOM % 1000 ))
SlurmdPort=$(( 27817 + RANDOM % 1000 ))
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$dbd_port
JobAcctGatherType=jobacct_gather/linux
JobCompType=jobcomp/none
NodeName=$host CPUs=$cpus RealMemory=$memory State=UNKNOWN
PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF=$dir/slurm.conf
mkdir -p "$(dirname "$system_conf")"
cp "$dir/slurm.conf" "$system_conf"

cat > "$dir/slurmdbd.conf" <<CONF
AuthType=auth/munge
DbdHost=localhost
DbdPort=$dbd_port
SlurmUser=root
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$db_port
StorageUser=slurm
StoragePass=$db_password
StorageLoc=slurm_acct_db
PidFile=$dir/slurmdbd.pid
LogFile=$dir/slurmdbd.log
CONF
chmod 600 "$dir/slurmdbd.conf"  # slurmdbd refuses a config others can read (the password)

munged --force --socket="$dir/munge/munge.socket" --pid-file="$dir/munged.pid" \
  --log-file="$dir/munged.log" --seed-file="$dir/munge/seed"
# the SLURM daemons and commands find munge's socket through its default path
mkdir -p /run/munge
ln -sf "$dir/munge/munge.socket" /run/munge/munge.socket.2

# the accounting database
mariadb-install-db --no-defaults --user=root --datadir="$dir/mysql" \
  --auth-root-authentication-method=socket >"$dir/mariadb-install.log" 2>&1 ||
  fail "mariadb-install-db failed"
mariadbd --no-defaults --user=root --datadir="$dir/mysql" --socket="$dir/mysql.sock" \
  --bind-address=127.0.0.1 --port="$db_port" --skip-name-resolve \
  --pid-file="$dir/mariadb.pid" --log-error="$dir/mariadb.log" </dev/null >"$dir/mariadbd.out" 2>&1 &
sql() { mariadb --no-defaults --socket="$dir/mysql.sock" -u root -e "$1"; }
wait_for 60 sql "SELECT 1" || fail "MariaDB did not start"
sql "CREATE DATABASE slurm_acct_db; CREATE USER 'slurm'@'127.0.0.1' IDENTIFIED BY '$db_password';
     GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';"
# slurmdbd reads slurmdbd.conf beside the slurm.conf that SLURM_CONF names
slurmdbd
wait_for 60 sacctmgr -n list cluster || fail "slurmdbd did not start"
sacctmgr -i add cluster tdcr-test >/dev/null
sacctmgr -i add account tdcr-test Description="tdcr-mdn test" Organization=tdcr-mdn >/dev/null
sacctmgr -i add user root Account=tdcr-test DefaultAccount=tdcr-test >/dev/null

slurmctld -f "$dir/slurm.conf"
slurmd -f "$dir/slurm.conf"
for _ in $(seq 60); do
  if sinfo -h -o %T 2>/dev/null | grep -q idle; then
    echo "slurm-cluster: up ($host, $cpus CPUs, $memory MB; SLURM_CONF=$dir/slurm.conf)"
    exit 0
  fi
  sleep 1
done
sinfo >&2 || true
fail "the node did not come up"
