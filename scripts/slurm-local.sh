#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, FOR TESTS ONLY (`trmrl compare --executor slurm`
# and its integration test): no authentication at all (AuthType=auth/none, CredType=cred/none),
# root as the Slurm user, all state under .deps/slurm (ignored by git). Never point real work
# or other users at it.
#
#   scripts/slurm-local.sh start    # installs Debian's slurm-wlm where it is missing, starts
#                                   # slurmctld and slurmd in the foreground mode (no systemd),
#                                   # in the background, and waits until the node is idle
#   scripts/slurm-local.sh stop     # scontrol shutdown
#   scripts/slurm-local.sh env      # prints the line that clients need: export SLURM_CONF=...
#
# Clients (sbatch, squeue, scancel) find the cluster through SLURM_CONF.
set -euo pipefail
cd "$(dirname "$0")/.."
DIR="$PWD/.deps/slurm"
CONF="$DIR/slurm.conf"
export SLURM_CONF="$CONF"

up() {
    [[ -f "$CONF" ]] && timeout 5 sinfo -h -o %T 2>/dev/null | grep -qE 'idle|mix|alloc'
}

case "${1:-}" in
start)
    if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v sbatch >/dev/null; then
        echo "slurm-local: installing Debian's slurm-wlm" >&2
        if ! { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm >/dev/null; }; then
            echo "slurm-local: 'apt-get install slurm-wlm' failed; it needs root and Debian's package lists" >&2
            exit 1
        fi
    fi
    if up; then
        echo "slurm-local: already up ($CONF)" >&2
        exit 0
    fi
    mkdir -p "$DIR/state" "$DIR/spool" "$DIR/log"
    # The node line as slurmd sees this machine (sockets, cores, memory), named localhost.
    node=$(slurmd -C | head -n 1 | sed -E 's/^NodeName=[^ ]+/NodeName=localhost/; s/ UpTime=.*//')
    cat > "$CONF" <<EOF
# Written by scripts/slurm-local.sh: a throwaway test cluster without authentication.
ClusterName=trmrl-test
SlurmctldHost=localhost
SlurmUser=root
SlurmdUser=root
AuthType=auth/none
CredType=cred/none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
JobAcctGatherType=jobacct_gather/none
MpiDefault=none
ReturnToService=2
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pidfile
SlurmdPidFile=$DIR/slurmd.pidfile
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
$node State=UNKNOWN
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF
    setsid slurmctld -D -i -f "$CONF" >"$DIR/log/slurmctld.out" 2>&1 < /dev/null &
    echo $! > "$DIR/slurmctld.pid"
    setsid slurmd -D -N localhost -f "$CONF" >"$DIR/log/slurmd.out" 2>&1 < /dev/null &
    echo $! > "$DIR/slurmd.pid"
    for _ in $(seq 1 120); do
        if up; then
            echo "slurm-local: up; clients need: export SLURM_CONF=$CONF" >&2
            exit 0
        fi
        sleep 0.5
    done
    echo "slurm-local: the node did not come up in 60 s; see $DIR/log/" >&2
    tail -n 5 "$DIR/log/slurmctld.log" "$DIR/log/slurmd.log" >&2 || true
    exit 1
    ;;
stop)
    if [[ -f "$CONF" ]]; then
        timeout 10 scontrol shutdown >/dev/null 2>&1 || true
    fi
    for d in slurmd slurmctld; do
        if [[ -f "$DIR/$d.pid" ]]; then
            pid=$(cat "$DIR/$d.pid")
            for _ in $(seq 1 20); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
            kill "$pid" 2>/dev/null || true
            rm -f "$DIR/$d.pid"
        fi
    done
    echo "slurm-local: stopped" >&2
    ;;
env)
    echo "export SLURM_CONF=$CONF"
    ;;
*)
    echo "usage: scripts/slurm-local.sh start|stop|env" >&2
    exit 2
    ;;
esac
