#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for tests and trying `supervisor campaign`
# under a real scheduler: munged, slurmctld and slurmd started by hand as root (no systemd),
# with their configuration, state, logs and pid files in one directory of the caller's.
#
#   one-node-cluster.sh start DIR   start what is not running; prints DIR's slurm.conf path
#   one-node-cluster.sh stop DIR    cancel DIR's cluster's jobs, stop its daemons by their pids
#
# Both are idempotent: `start` on a running cluster only waits for the node to be idle, and
# `stop` on one that is down (or a DIR that never held one) does nothing. munged is the
# machine's (its socket is Slurm's default): `start` uses one that answers, or starts it and
# notes its pid in DIR, and `stop` stops it only then. tests/tests/slurm.rs runs this; the
# recipe is Debian's slurm-wlm 22.05 and munge 0.5.
set -euo pipefail

usage() {
    echo "usage: $0 start DIR | stop DIR" >&2
    exit 2
}
[ $# -eq 2 ] || usage
cmd=$1
dir=$2
# How long `start` waits for the node to be idle, and `stop` for a daemon to exit.
timeout_s=${ONE_NODE_TIMEOUT_S:-60}

die() {
    echo "one-node-cluster: $*" >&2
    exit 1
}

# Whether pid $1 is a live (not zombie) process named $2: a pid file outlives its daemon,
# and its number may be another process's by now.
alive_as() {
    local pid=$1 name=$2 state
    [ -n "$pid" ] && [ -r "/proc/$pid/stat" ] || return 1
    [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = "$name" ] || return 1
    state=$(sed 's/^.*) //' "/proc/$pid/stat" 2>/dev/null | cut -d' ' -f1)
    [ "$state" != Z ]
}

pid_in() {
    [ -f "$1" ] && tr -dc '0-9' <"$1" || true
}

munge_answers() {
    munge -n 2>/dev/null | unmunge >/dev/null 2>&1
}

# Stops the process in pid file $1 if it is still $2: TERM, then KILL after the timeout.
stop_pidfile() {
    local file=$1 name=$2 pid waited=0
    pid=$(pid_in "$file")
    if alive_as "$pid" "$name"; then
        kill -TERM "$pid" 2>/dev/null || true
        while alive_as "$pid" "$name"; do
            if [ "$waited" -ge $((timeout_s * 10)) ]; then
                echo "one-node-cluster: $name (pid $pid) ignored SIGTERM for ${timeout_s}s: SIGKILL" >&2
                kill -KILL "$pid" 2>/dev/null || true
            fi
            sleep 0.1
            waited=$((waited + 1))
            [ "$waited" -lt $((timeout_s * 20)) ] || die "$name (pid $pid) survived SIGKILL"
        done
        echo "one-node-cluster: stopped $name (pid $pid)" >&2
    fi
    rm -f "$file"
}

start() {
    [ "$(id -u)" -eq 0 ] || die "start needs root (munged's key, slurmd running jobs as any user)"
    local missing=()
    for c in munged munge unmunge slurmctld slurmd sinfo sbatch squeue scancel; do
        command -v "$c" >/dev/null 2>&1 || missing+=("$c")
    done
    [ ${#missing[@]} -eq 0 ] || die "missing ${missing[*]}: install Slurm and munge, on Debian \`apt-get install --no-install-recommends slurm-wlm munge\`"

    mkdir -p "$dir"
    dir=$(cd "$dir" && pwd)
    mkdir -p "$dir/state" "$dir/spool" "$dir/log"
    local conf=$dir/slurm.conf host
    host=$(hostname -s)

    # munge: the key Debian's package made (or one made now), and a daemon that answers.
    if [ ! -s /etc/munge/munge.key ]; then
        mkdir -p /etc/munge
        mungekey -c -f -k /etc/munge/munge.key
    fi
    chown munge:munge /etc/munge/munge.key
    chmod 0400 /etc/munge/munge.key
    if ! munge_answers; then
        # /run is a tmpfs: its munge directory is gone after a reboot, or was never made
        # where the package's service never ran.
        mkdir -p /run/munge /var/log/munge /var/lib/munge
        chown munge:munge /run/munge /var/log/munge /var/lib/munge
        chmod 0755 /run/munge
        # A munged killed without cleaning up leaves its pid file and socket; --force
        # removes what no live daemon holds.
        setpriv --reuid=munge --regid=munge --init-groups \
            munged --force </dev/null >>"$dir/log/munged.out" 2>&1 ||
            die "munged did not start: $(tail -n 5 "$dir/log/munged.out" /var/log/munge/munged.log 2>/dev/null)"
        local i
        for i in $(seq 1 100); do
            munge_answers && break
            sleep 0.1
        done
        munge_answers || die "munged does not answer: $(tail -n 5 /var/log/munge/munged.log 2>/dev/null)"
        cp /run/munge/munged.pid "$dir/munged.pid"
        echo "one-node-cluster: started munged (pid $(pid_in "$dir/munged.pid"))" >&2
    fi

    # Everything of the cluster's in $dir, nothing in /etc/slurm: a test's cluster is its own.
    cat >"$conf.new" <<EOF
# Written by tools/slurm/one-node-cluster.sh: one node, this machine, its daemons as root.
ClusterName=onenode
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
MailProg=/bin/true
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
NodeName=$host NodeAddr=127.0.0.1 CPUs=$(nproc --all) State=UNKNOWN
PartitionName=onenode Nodes=ALL Default=YES MaxTime=30 State=UP
EOF
    mv "$conf.new" "$conf"
    export SLURM_CONF=$conf

    if ! alive_as "$(pid_in "$dir/slurmctld.pid")" slurmctld; then
        rm -f "$dir/slurmctld.pid"
        # Its descriptors are files: a daemon holding the caller's pipes would keep a
        # test's read of this script's output open for ever.
        slurmctld -f "$conf" </dev/null >>"$dir/log/slurmctld.out" 2>&1 ||
            die "slurmctld did not start: $(tail -n 5 "$dir/log/slurmctld.log" 2>/dev/null)"
    fi
    if ! alive_as "$(pid_in "$dir/slurmd.pid")" slurmd; then
        rm -f "$dir/slurmd.pid"
        slurmd -f "$conf" </dev/null >>"$dir/log/slurmd.out" 2>&1 ||
            die "slurmd did not start: $(tail -n 5 "$dir/log/slurmd.log" 2>/dev/null)"
    fi

    local waited=0 state=""
    while :; do
        state=$(sinfo -h -o %t 2>/dev/null || true)
        [ "$state" = idle ] && break
        if [ "$waited" -ge $((timeout_s * 5)) ]; then
            die "the node is not idle after ${timeout_s}s (sinfo: '${state}'); slurmctld.log: $(tail -n 5 "$dir/log/slurmctld.log" 2>/dev/null); slurmd.log: $(tail -n 5 "$dir/log/slurmd.log" 2>/dev/null)"
        fi
        sleep 0.2
        waited=$((waited + 1))
    done
    echo "$conf"
}

stop() {
    [ -d "$dir" ] || exit 0
    dir=$(cd "$dir" && pwd)
    local conf=$dir/slurm.conf
    # Jobs first, while slurmctld is up, so no job step outlives the daemons.
    if [ -f "$conf" ] && alive_as "$(pid_in "$dir/slurmctld.pid")" slurmctld; then
        export SLURM_CONF=$conf
        scancel --quiet --full --user=root 2>/dev/null || true
        local waited=0
        while [ -n "$(squeue -h -o %A 2>/dev/null || true)" ] && [ "$waited" -lt $((timeout_s * 5)) ]; do
            sleep 0.2
            waited=$((waited + 1))
        done
    fi
    stop_pidfile "$dir/slurmd.pid" slurmd
    stop_pidfile "$dir/slurmctld.pid" slurmctld
    # Only a munged this script started: another one is the machine's, others may use it.
    stop_pidfile "$dir/munged.pid" munged
}

case $cmd in
start) start ;;
stop) stop ;;
*) usage ;;
esac
