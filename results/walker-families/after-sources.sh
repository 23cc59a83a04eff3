#!/usr/bin/env bash
# Session 25: when a family's 400k source has finished (summary.json), start its two 60k
# warm-start continuations (task-blind and oracle, one list each, in the background), and
# when both have finished, run eval.sh for the family. Usage: after-sources.sh BIN FAMILY...
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=${1:?usage: after-sources.sh BIN FAMILY...}
shift
done_run() { [[ -f $1/summary.json ]]; }
for family in "$@"; do
    src=runs/walker-$family/sac-multitask-s0
    while ! done_run "$src"; do sleep 60; done
    out=runs/walker-$family-warm
    mkdir -p "$out"
    for algo in sac-oracle sac-multitask; do
        (NICE=19 BUDGET=462000 setsid nohup scripts/walker-jobs.sh "$bin" \
            --set family.preset="$family" --set warm_start="$src" "$out/$algo-s0" \
            > /dev/null 2>&1 < /dev/null &)
    done
done
for family in "$@"; do
    out=runs/walker-$family-warm
    while ! { done_run "$out/sac-oracle-s0" && done_run "$out/sac-multitask-s0"; }; do sleep 60; done
    nice -n 19 results/walker-families/eval.sh "$family" "$bin"
done
