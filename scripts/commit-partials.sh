#!/usr/bin/env bash
# Every 15 minutes, copies the curves of a comparison's unfinished runs (progress.csv, evals.csv,
# config.toml; never a checkpoint) into RESULTS/running/NAME and commits those paths, so that a
# session cut off mid-run leaves its partial curves on main. A run that has finished is left to
# scripts/collect-results.sh.
#   scripts/commit-partials.sh OUT RESULTS        # e.g. runs/walker-speed results/walker-speed
# Run it detached (setsid nohup ... &); it commits only the RESULTS/running paths.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: commit-partials.sh OUT RESULTS}
results=${2:?usage: commit-partials.sh OUT RESULTS}
while true; do
    for run in "$out"/*/; do
        run=${run%/}
        [[ -f $run/progress.csv && ! -f $run/summary.json ]] || continue
        dst=$results/running/$(basename "$run")
        mkdir -p "$dst"
        for f in progress.csv evals.csv config.toml; do
            [[ -f $run/$f ]] && cp "$run/$f" "$dst/"
        done
    done
    if [[ -d $results/running ]]; then
        git add "$results/running" 2> /dev/null
        git commit -q -m "running jobs: partial progress ($(date -u +%H:%M) UTC)" -- "$results/running" 2> /dev/null
    fi
    sleep 900
done
