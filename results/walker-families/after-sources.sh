#!/usr/bin/env bash
# Session 25: when a family's 400k source runs/walker-FAMILY/sac-multitask-s0 has finished
# (summary.json), start its two 60k warm-start continuations in the background (one
# walker-jobs.sh list each): task-blind in runs/walker-FAMILY-warm/sac-multitask-s0, the
# oracle in ORACLE_DIR; when both have finished, run eval.sh on them. Each family is watched
# on its own, so one family's wait does not hold up another's evaluation.
# Usage: after-sources.sh BIN FAMILY:ORACLE_DIR...
#   wide:runs/walker-wide-warm/sac-oracle-s0 speed:runs/walker-speed/sac-oracle-s0
# (the speed family's oracle sits in the layout of experiments/walker-speed.toml).
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=${1:?usage: after-sources.sh BIN FAMILY:ORACLE_DIR...}
shift
done_run() { [[ -f $1/summary.json ]]; }
watch() {
    local family=${1%%:*} oracle=${1#*:}
    local src=runs/walker-$family/sac-multitask-s0
    local blind=runs/walker-$family-warm/sac-multitask-s0
    while ! done_run "$src"; do sleep 60; done
    mkdir -p "$(dirname "$blind")" "$(dirname "$oracle")"
    for out in "$oracle" "$blind"; do
        # A list already at work on this folder (a second start of this script) is left alone.
        if pgrep -f "walker-jobs.sh .* $out\$" > /dev/null; then continue; fi
        if done_run "$out"; then continue; fi
        (NICE=19 BUDGET=462000 setsid nohup scripts/walker-jobs.sh "$bin" \
            --set family.preset="$family" --set warm_start="$src" "$out" \
            > /dev/null 2>&1 < /dev/null &)
    done
    while ! { done_run "$oracle" && done_run "$blind"; }; do sleep 60; done
    [[ -f $oracle.eval.done ]] || nice -n 19 results/walker-families/eval.sh "$bin" "$src" "$blind" "$oracle"
}
for item in "$@"; do
    watch "$item" &
done
wait
