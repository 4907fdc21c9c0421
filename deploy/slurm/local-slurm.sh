#!/usr/bin/env bash
# A single-node SLURM cluster on this machine, for trying `acr-grid emit-slurm` for real (and for
# the test that does, tests/tests/grid_slurm.rs). Not for production clusters: those have their
# own administrators and configs.
#
#   deploy/slurm/local-slurm.sh start    # install if needed (apt-get), start munged, slurmctld, slurmd
#   deploy/slurm/local-slurm.sh env      # print `export SLURM_CONF=…` for sbatch/squeue/sinfo
#   deploy/slurm/local-slurm.sh stop     # stop the daemons this script started
#
# Everything it writes lives in $ACR_SLURM_DIR (default /var/tmp/acr-local-slurm): slurm.conf,
# the daemons' state, pid and log files. The system's /etc/slurm is not touched; the client
# commands find the config through SLURM_CONF, which `start` and `env` print. One node (this
# host, its CPUs and memory), one partition `local`, jobs placed per core (cons_tres, CR_Core),
# no accounting, no cgroups (proctrack/linuxproc), daemons run as root.
#
# Installing needs root and apt-get (Debian packages slurmctld, slurmd, slurm-client, munge).
# Exit status: 0 on success; 3 when SLURM is not installed and cannot be installed here (not
# root, no apt-get, the install failed): the caller may skip; 1 on any other failure (a daemon
# that does not come up), with its log's tail on stderr.
set -euo pipefail

STATE="${ACR_SLURM_DIR:-/var/tmp/acr-local-slurm}"
CONF="$STATE/slurm.conf"
PACKAGES=(slurmctld slurmd slurm-client munge)

log() { echo "local-slurm: $*" >&2; }
die() { log "$1"; exit "${2:-1}"; }

have_slurm() {
  command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v sbatch >/dev/null \
    && command -v munged >/dev/null
}

install_slurm() {
  have_slurm && return 0
  [[ $(id -u) -eq 0 ]] || die "SLURM is not installed and installing it needs root (apt-get install ${PACKAGES[*]})" 3
  command -v apt-get >/dev/null || die "SLURM is not installed and there is no apt-get to install it with" 3
  log "installing ${PACKAGES[*]} with apt-get"
  local started=$SECONDS
  if ! DEBIAN_FRONTEND=noninteractive apt-get update -q >"$STATE/apt.log" 2>&1 \
    || ! DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${PACKAGES[@]}" >>"$STATE/apt.log" 2>&1; then
    tail -n 20 "$STATE/apt.log" >&2
    die "apt-get could not install ${PACKAGES[*]} (log: $STATE/apt.log)" 3
  fi
  have_slurm || die "apt-get ran but slurmctld, slurmd, sbatch or munged is still missing" 3
  log "installed in $((SECONDS - started)) s"
}

# munged must run for any SLURM daemon or client to authenticate.
start_munge() {
  if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    return 0
  fi
  if [[ ! -s /etc/munge/munge.key ]]; then
    log "creating /etc/munge/munge.key"
    mungekey --create --keyfile /etc/munge/munge.key
    chown munge:munge /etc/munge/munge.key
    chmod 600 /etc/munge/munge.key
  fi
  mkdir -p /run/munge /var/log/munge /var/lib/munge
  chown munge:munge /run/munge /var/log/munge /var/lib/munge
  chmod 755 /run/munge
  log "starting munged"
  if command -v runuser >/dev/null; then
    runuser -u munge -- /usr/sbin/munged
  else
    /usr/sbin/munged --force
  fi
  touch "$STATE/munged.ours"
  for _ in $(seq 1 50); do
    munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && return 0
    sleep 0.1
  done
  die "munged did not come up (see /var/log/munge/munged.log)"
}

write_conf() {
  local host cpus mem
  host=$(hostname -s)
  cpus=$(nproc)
  # Leave the system some memory; SLURM refuses a node that reports less than RealMemory.
  mem=$(awk '/MemTotal/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)
  mkdir -p "$STATE/ctld" "$STATE/d"
  cat >"$CONF" <<EOF
# Written by deploy/slurm/local-slurm.sh: a single-node cluster on $host.
ClusterName=acr-local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
SlurmctldPort=6917
SlurmdPort=6918
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/d
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$STATE/slurmctld.log
SlurmdLogFile=$STATE/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SwitchType=switch/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
MinJobAge=300
KillWait=10
Waittime=0
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
}

alive() { [[ -s "$1" ]] && kill -0 "$(cat "$1")" 2>/dev/null; }

start() {
  mkdir -p "$STATE"
  install_slurm
  start_munge
  export SLURM_CONF="$CONF"
  if alive "$STATE/slurmctld.pid" && alive "$STATE/slurmd.pid" && scontrol ping >/dev/null 2>&1; then
    log "already running"
  else
    stop_daemons
    write_conf
    log "starting slurmctld and slurmd ($CONF)"
    slurmctld -f "$CONF" || { tail -n 20 "$STATE/slurmctld.log" >&2 || true; die "slurmctld did not start"; }
    slurmd -f "$CONF" || { tail -n 20 "$STATE/slurmd.log" >&2 || true; die "slurmd did not start"; }
  fi
  # The node is usable once the controller sees it idle (or already running jobs).
  local state=""
  for _ in $(seq 1 300); do
    state=$(sinfo -h -N -o %T 2>/dev/null | head -n 1 || true)
    case "$state" in
      idle|mixed|allocated) echo "export SLURM_CONF=$CONF"; return 0 ;;
    esac
    sleep 0.2
  done
  tail -n 20 "$STATE/slurmctld.log" >&2 || true
  tail -n 20 "$STATE/slurmd.log" >&2 || true
  die "the node did not become idle within 60 s (state: ${state:-none})"
}

stop_pid() {
  local file=$1 pid
  alive "$file" || return 0
  pid=$(cat "$file")
  kill "$pid" 2>/dev/null || true
  for _ in $(seq 1 100); do
    kill -0 "$pid" 2>/dev/null || return 0
    sleep 0.1
  done
  kill -9 "$pid" 2>/dev/null || true
}

stop_daemons() {
  stop_pid "$STATE/slurmd.pid"
  stop_pid "$STATE/slurmctld.pid"
}

stop() {
  if [[ -f "$CONF" ]] && alive "$STATE/slurmctld.pid"; then
    SLURM_CONF="$CONF" scancel --full --quiet --user="$(id -un)" 2>/dev/null || true
  fi
  stop_daemons
  if [[ -f "$STATE/munged.ours" ]]; then
    stop_pid /run/munge/munged.pid
    rm -f "$STATE/munged.ours"
  fi
  log "stopped"
}

case "${1:-}" in
  start) start ;;
  stop) stop ;;
  env) echo "export SLURM_CONF=$CONF" ;;
  *) echo "usage: $0 start|stop|env" >&2; exit 2 ;;
esac
