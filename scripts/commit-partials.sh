#!/usr/bin/env bash
# Every 15 minutes, copies the curves of a comparison's unfinished runs (progress.csv, evals.csv,
# config.toml; never a checkpoint) into RESULTS/running/NAME and commits those paths, so that a
# session cut off mid-run leaves its partial curves on main. A run that has finished loses its
# partial copy (scripts/collect-results.sh collects the whole run).
#   scripts/commit-partials.sh OUT RESULTS        # e.g. runs/walker-speed results/walker-speed
# Run it detached (setsid nohup ... &); it commits only the RESULTS/running paths.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: commit-partials.sh OUT RESULTS}
results=${2:?usage: commit-partials.sh OUT RESULTS}
while true; do
    for run in "$out"/*/; do
        run=${run%/}
        dst=$results/running/$(basename "$run")
        if [[ -f $run/summary.json ]]; then
            rm -rf "$dst"
            continue
        fi
        [[ -f $run/progress.csv ]] || continue
        mkdir -p "$dst"
        for f in progress.csv evals.csv config.toml; do
            [[ -f $run/$f ]] && cp "$run/$f" "$dst/"
        done
    done
    # -A also stages the removed copies of finished runs; both fail quietly when nothing changed.
    git add -A -- "$results/running" > /dev/null 2>&1
    git commit -q -m "running jobs: partial progress ($(date -u +%H:%M) UTC)" -- "$results/running" > /dev/null 2>&1
    sleep 900
done
