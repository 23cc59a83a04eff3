#!/usr/bin/env bash
# Runs walker jobs of the 400k comparison one after another, each a `trmrl train` process on
# one core, and resumes any job whose folder already holds a run (`train --resume`, which
# continues it exactly from its last atomic checkpoint). Start two of these, one per core,
# detached from the session, so that a session's end only pauses them:
#
#   (NICE=19 setsid nohup scripts/walker-jobs.sh target/runbin/trmrl runs/walker-walks/pearl-s2 \
#       > /dev/null 2>&1 < /dev/null &)
#
# Usage: scripts/walker-jobs.sh BIN [--set KEY=VALUE ...] OUT...
#   BIN   a copy of the trmrl binary (copy it out of target/ so rebuilds don't change a job)
#   OUT   a folder named ALGO-sSEED (trmrl-s0, trmrl-ls-s1, sac-multitask-s2, ...)
#   --set extra settings for every new job of the list (ignored on resume: the run keeps its config)
# Each job logs to OUT.log; a job that fails stops the list with its exit status.
# NICE=19 lowers the list's priority so that a session's builds and tests take the cores
# first. `nice` alone does not do that here: a list started with setsid is its own scheduling
# autogroup (Linux's sched_autogroup), and a nice value only ranks processes within their
# group, so the script also writes it to /proc/self/autogroup, which covers every job it runs.
set -euo pipefail
if [[ -n ${NICE:-} ]]; then
    renice -n "$NICE" -p $$ > /dev/null
    if [[ -w /proc/self/autogroup ]]; then
        echo "$NICE" > /proc/self/autogroup
    fi
fi
[[ $# -ge 2 ]] || { sed -n 2,18p "$0" >&2; exit 2; }
bin=$1
shift
extra=()
while [[ $# -gt 0 && $1 == --set ]]; do
    extra+=("$1" "$2")
    shift 2
done
[[ $# -ge 1 ]] || { echo "walker-jobs: no OUT folder given" >&2; exit 2; }
budget=${BUDGET:-400000}
for out in "$@"; do
    name=$(basename "$out")
    if [[ ! $name =~ ^(.+)-s([0-9]+)$ ]]; then
        echo "walker-jobs: $out is not named ALGO-sSEED" >&2
        exit 2
    fi
    algo=${BASH_REMATCH[1]}
    seed=${BASH_REMATCH[2]}
    mkdir -p "$(dirname "$out")"
    if [[ -f $out/summary.json ]]; then
        echo "$(date -Is) $out is finished" >> "$out.log"
        continue
    fi
    echo "$(date -Is) start $out" >> "$out.log"
    if [[ -f $out/config.toml ]]; then
        "$bin" train --resume "$out" --quiet >> "$out.log" 2>&1
    else
        "$bin" train --algo "$algo" --env walker --seed "$seed" --preset walker \
            --set "meta.budget=$budget" "${extra[@]}" --quiet --out "$out" >> "$out.log" 2>&1
    fi
    echo "$(date -Is) done $out" >> "$out.log"
done
