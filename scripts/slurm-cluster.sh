#!/usr/bin/env bash
# A one-node Slurm cluster in a folder, without systemd: for the Slurm tests and for trying
# `learner sweep --launcher slurm` on one machine.
#
#   scripts/slurm-cluster.sh start DIR [CTLD_PORT SLURMD_PORT]   # prints `export SLURM_CONF=DIR/slurm.conf`
#   scripts/slurm-cluster.sh stop DIR
#   scripts/slurm-cluster.sh install                            # apt-get install slurm-wlm munge
#
# With DTPPO_SLURM_OWNER_PID=<pid> in the environment, `start` also leaves a watcher that stops
# the cluster and removes DIR when that process exits (the tests' teardown).
#
# Every file (config, state, spool, logs, pid files) lives under DIR, and the cluster name and
# ports are its own, so several clusters can run side by side (one per test process). munged is
# shared: started only when no munge daemon answers. Needs root (SlurmUser=root).
set -euo pipefail

need() {
    for b in munged munge unmunge slurmctld slurmd sinfo sbatch squeue scancel; do
        command -v "$b" >/dev/null 2>&1 || return 1
    done
}

install() {
    need && return 0
    if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
        echo "slurm-cluster: Slurm and munge are not installed and cannot be installed here (needs root and apt-get):" >&2
        echo "  install the Debian packages slurm-wlm and munge (apt-get install slurm-wlm munge)" >&2
        return 1
    fi
    # One installer at a time (several test processes may get here together).
    exec 9>/tmp/dtppo-slurm-install.lock
    flock 9
    need && return 0
    echo "slurm-cluster: installing slurm-wlm and munge with apt-get" >&2
    { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge; } >&2 || {
        echo "slurm-cluster: apt-get install slurm-wlm munge failed; install them by hand" >&2
        return 1
    }
    need
}

munge_up() {
    if echo x | munge 2>/dev/null | unmunge >/dev/null 2>&1; then return 0; fi
    [ -s /etc/munge/munge.key ] || {
        echo "slurm-cluster: /etc/munge/munge.key missing (the munge package creates it; or run mungekey)" >&2
        return 1
    }
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    chown munge:munge /run/munge /var/log/munge /var/lib/munge 2>/dev/null || true
    # Two starters may race: the loser's munged exits (socket in use); the check below decides.
    if id munge >/dev/null 2>&1; then
        runuser -u munge -- munged --force 2>/dev/null || munged --force 2>/dev/null || true
    else
        munged --force 2>/dev/null || true
    fi
    for _ in $(seq 50); do
        echo x | munge 2>/dev/null | unmunge >/dev/null 2>&1 && return 0
        sleep 0.1
    done
    echo "slurm-cluster: munged does not answer" >&2
    return 1
}

start() {
    local dir=$1 ctld=${2:-} slurmd_port=${3:-}
    [ -n "$ctld" ] || ctld=$((20000 + RANDOM % 20000))
    [ -n "$slurmd_port" ] || slurmd_port=$((ctld + 1))
    install
    munge_up
    mkdir -p "$dir"/state "$dir"/spool
    dir=$(cd "$dir" && pwd)
    local host cpus mem name
    host=$(hostname -s)
    cpus=$(nproc)
    # DTPPO_SLURM_CPUS declares more cores than the machine has (make slurm-up: what the
    # default sweeps ask a task for); slurmd then takes the configured count as given.
    local overrides=""
    if [ -n "${DTPPO_SLURM_CPUS:-}" ] && [ "$DTPPO_SLURM_CPUS" -gt "$cpus" ]; then
        cpus=$DTPPO_SLURM_CPUS
        overrides="SlurmdParameters=config_overrides"
    fi
    mem=$(awk '/MemTotal/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)
    name=dtppo$(printf '%s' "$dir" | cksum | cut -d' ' -f1)
    cat >"$dir/slurm.conf" <<EOF
ClusterName=$name
SlurmctldHost=$host
SlurmctldPort=$ctld
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ReturnToService=2
MinJobAge=5
KillWait=5
SchedulerParameters=sched_interval=2
$overrides
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
    export SLURM_CONF=$dir/slurm.conf
    slurmctld -f "$SLURM_CONF"
    slurmd -f "$SLURM_CONF" -N "$host"
    # With DTPPO_SLURM_OWNER_PID (the tests): stop the cluster and remove DIR once that process is gone.
    if [ -n "${DTPPO_SLURM_OWNER_PID:-}" ]; then
        setsid bash -c 'while kill -0 "$1" 2>/dev/null; do sleep 1; done; "$2" stop "$3"; rm -rf "$3"' \
            _ "$DTPPO_SLURM_OWNER_PID" "$(cd "$(dirname "$0")" && pwd)/$(basename "$0")" "$dir" </dev/null >/dev/null 2>&1 &
    fi
    for _ in $(seq 150); do
        if sinfo -h -o '%t' 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then
            echo "export SLURM_CONF=$SLURM_CONF"
            return 0
        fi
        sleep 0.2
    done
    echo "slurm-cluster: the node did not come up; see $dir/slurmctld.log and $dir/slurmd.log" >&2
    sinfo >&2 || true
    stop "$dir"
    return 1
}

stop() {
    local dir=$1
    for d in slurmd slurmctld; do
        local f=$dir/$d.pid
        [ -f "$f" ] || continue
        local pid
        pid=$(cat "$f")
        kill "$pid" 2>/dev/null || true
        for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        kill -9 "$pid" 2>/dev/null || true
        rm -f "$f"
    done
}

case "${1:-}" in
    start) shift; [ $# -ge 1 ] || { echo "usage: $0 start DIR [CTLD_PORT SLURMD_PORT]" >&2; exit 2; }; start "$@" ;;
    stop) [ $# -eq 2 ] || { echo "usage: $0 stop DIR" >&2; exit 2; }; stop "$2" ;;
    install) install ;;
    *) echo "usage: $0 start DIR [CTLD_PORT SLURMD_PORT] | stop DIR | install" >&2; exit 2 ;;
esac
