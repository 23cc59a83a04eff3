#!/usr/bin/env bash
# Evaluates every finished run of a comparison on the held-out tasks, once, the way the README's
# tables do: `trmrl eval DIR --seed 1`, paired by task against the baseline and the reference
# runs of the same seed where those have finished, and `trmrl crossed DIR` for the adaptive
# agents. Printouts go to DIR/eval-test.txt and DIR/crossed-test.txt, next to the CSV and JSON
# files the commands write, so that scripts/collect-results.sh copies them.
#   scripts/eval-finished.sh BIN OUT [BASELINE [REFERENCE]]
#   scripts/eval-finished.sh target/debug/trmrl runs/walker-speed sac-multitask sac-oracle
# A run has finished when its summary.json exists. Safe to call again (it skips what is done)
# and to call in a loop beside the running comparison:
#   while sleep 600; do scripts/eval-finished.sh BIN OUT sac-multitask sac-oracle; done
set -euo pipefail
bin=${1:?usage: eval-finished.sh BIN OUT [BASELINE [REFERENCE]]}
out=${2:?usage: eval-finished.sh BIN OUT [BASELINE [REFERENCE]]}
baseline=${3:-}
reference=${4:-}
for run in "$out"/*/; do
  run=${run%/}
  [[ -f $run/summary.json ]] || continue
  name=$(basename "$run")
  seed=${name##*-s}
  algo=${name%-s*}
  if [[ ! -f $run/eval-test.txt ]]; then
    against=()
    for other in "$baseline" "$reference"; do
      [[ -n $other && $other != "$algo" && -f $out/$other-s$seed/summary.json ]] &&
        against+=(--against "$out/$other-s$seed")
    done
    "$bin" eval "$run" --seed 1 "${against[@]}" > "$run/eval-test.txt.tmp" 2>&1
    mv "$run/eval-test.txt.tmp" "$run/eval-test.txt"
    echo "evaluated $run"
  fi
  case $algo in
    trmrl | trmrl-ls | pearl)
      if [[ ! -f $run/crossed-test.txt ]]; then
        "$bin" crossed "$run" --seed 1 > "$run/crossed-test.txt.tmp" 2>&1
        mv "$run/crossed-test.txt.tmp" "$run/crossed-test.txt"
        echo "crossed $run"
      fi
      ;;
  esac
done
