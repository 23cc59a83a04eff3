#!/usr/bin/env bash
# Evaluates every finished run of a comparison on the held-out tasks, once, the way the README's
# tables do: `trmrl eval DIR --seed 1`, paired by task against the baseline and the reference
# runs of the same seed where those have been evaluated, and `trmrl crossed DIR` for the
# adaptive agents. Printouts go to DIR/eval-test.txt and DIR/crossed-test.txt, next to the CSV
# and JSON files the commands write, so that scripts/collect-results.sh copies them.
#   scripts/eval-finished.sh BIN OUT [BASELINE [REFERENCE]]
#   scripts/eval-finished.sh target/debug/trmrl runs/walker-speed sac-multitask sac-oracle
# A run has finished when its summary.json exists. The baseline's and the reference's runs are
# evaluated first, so that the others can be paired with them. Safe to call again (it skips
# what is done, and evaluates a run again once a baseline or reference run of its seed that it
# is not yet paired with has been evaluated; delete a run's eval-test.txt to evaluate it again
# for any other reason) and to call in a loop beside the running comparison:
#   while sleep 600; do scripts/eval-finished.sh BIN OUT sac-multitask sac-oracle; done
# A failed evaluation is reported and the others go on; the script then exits non-zero.
set -uo pipefail
bin=${1:?usage: eval-finished.sh BIN OUT [BASELINE [REFERENCE]]}
out=${2:?usage: eval-finished.sh BIN OUT [BASELINE [REFERENCE]]}
baseline=${3:-}
reference=${4:-}
[[ -d $out ]] || { echo "eval-finished.sh: no directory $out" >&2; exit 2; }
failed=0

# Runs `$bin $cmd $run ...` once into $run/$cmd-test.txt (through a hidden temporary file).
once() {
  local cmd=$1 run=$2
  shift 2
  local txt=$run/$cmd-test.txt tmp=$run/.$cmd-test.txt.tmp
  [[ -f $txt ]] && return 0
  if "$bin" "$cmd" "$run" --seed 1 "$@" > "$tmp" 2>&1; then
    mv "$tmp" "$txt"
    echo "$cmd: $run"
  else
    echo "$cmd failed on $run: see $tmp" >&2
    failed=1
  fi
}

evaluate() {
  local run=${1%/}
  [[ -f $run/summary.json ]] || return 0
  local name seed algo other
  name=$(basename "$run")
  seed=${name##*-s}
  algo=${name%-s*}
  local pairs=() against=() path
  for other in "$baseline" "$reference"; do
    [[ -n $other && $other != "$algo" && -f $out/$other-s$seed/eval-test.csv ]] &&
      pairs+=("$out/$other-s$seed")
  done
  for path in ${pairs[@]+"${pairs[@]}"}; do
    against+=(--against "$path")
  done
  # A run evaluated before its seed's reference (or baseline) was is evaluated again once that
  # one has been, so that every run ends paired with both (the baseline itself excepted: the
  # reference's evaluation carries that pair). The superseded printout is kept, hidden.
  # A run restored from committed results has no checkpoint to evaluate again: its printout
  # stays, and scripts/paired.py pairs its eval-test.csv with the new run's.
  if [[ -f $run/eval-test.txt && $algo != "$baseline" && -f $run/checkpoint.bin ]]; then
    for path in ${pairs[@]+"${pairs[@]}"}; do
      if ! grep -qF -- "\"run\": \"$path\"" "$run/eval-test.json" 2> /dev/null; then
        mv "$run/eval-test.txt" "$run/.eval-test.txt.prev"
        echo "eval: $run again, to pair it with $path"
        break
      fi
    done
  fi
  once eval "$run" ${against[@]+"${against[@]}"}
  case $algo in
    trmrl | trmrl-ls | pearl) once crossed "$run" ;;
  esac
}

for first in "$baseline" "$reference"; do
  [[ -n $first ]] || continue
  for run in "$out/$first"-s*/; do
    [[ -d $run ]] && evaluate "$run"
  done
done
for run in "$out"/*/; do
  evaluate "$run"
done
exit $failed
