#!/usr/bin/env bash
# Picks a long comparison up in a checkout that has lost its runs/ folder (a fresh clone, a new
# machine): copies the finished runs of its committed results back into OUT, builds, and starts
# the jobs and the held-out evaluation loop detached from the shell, at nice 19.
#
#   scripts/resume-comparison.sh CONFIG OUT RESULTS [JOB...]
#   scripts/resume-comparison.sh experiments/walker-speed.toml runs/walker-speed results/walker-speed 4 5
#
# - A run folder of RESULTS with summary.json is copied into OUT unless OUT has that folder.
#   The comparison counts it as done, and `trmrl eval --against` reads only its eval-test.csv,
#   so the new runs pair with it as with one trained here. Running jobs' partial copies (no
#   summary.json) are not copied: a run without its checkpoint starts again from nothing.
# - Refused where OUT holds a checkpoint of an unfinished job: a run resumes only with the
#   binary that started it (its progress.csv columns), so resume those with that binary.
# - The build is copied to target/runbin-COMMIT (with eval-finished.sh), so that later builds
#   do not change the running jobs.
# - Without JOB numbers: `trmrl compare --jobs 2` (the new jobs in the file's order, two at a
#   time). With them: one `compare --run-job K` per number (`trmrl compare --dry-run` lists
#   the jobs, algorithms outer, seeds inner; K counts from 0).
# - The loop runs scripts/eval-finished.sh every 10 minutes with the file's `baseline` and
#   `reference`.
# Logs: OUT/compare.log or OUT/jobK.log, OUT/eval-finished.log. DRY=1 prints the commands and
# starts nothing (it still restores and builds).
set -euo pipefail
cd "$(dirname "$0")/.."
usage() { sed -n 6,7p "$0" >&2; exit 2; }
[[ $# -ge 3 ]] || usage
config=$1 out=$2 results=$3
shift 3
[[ -f $config ]] || { echo "resume-comparison.sh: no comparison file $config" >&2; exit 2; }
[[ -d $results ]] || { echo "resume-comparison.sh: no results folder $results" >&2; exit 2; }
for k in "$@"; do
    [[ $k =~ ^[0-9]+$ ]] || { echo "resume-comparison.sh: job '$k' is not a number" >&2; exit 2; }
done

mkdir -p "$out"
for ckpt in "$out"/*/checkpoint.bin; do
    [[ -f $ckpt ]] || continue
    run=$(dirname "$ckpt")
    if [[ ! -f $run/summary.json ]]; then
        echo "resume-comparison.sh: $run has a checkpoint of an unfinished job; resume it with the binary that started it (results/*/STATE.md), not a new build" >&2
        exit 1
    fi
done

restored=0
for run in "$results"/*/; do
    run=${run%/}
    name=$(basename "$run")
    [[ -f $run/summary.json && ! -e $out/$name ]] || continue
    cp -r "$run" "$out/$name"
    restored=$((restored + 1))
done
echo "restored $restored finished runs from $results into $out"

scripts/setup-mujoco.sh
cargo test --workspace --no-run
commit=$(git rev-parse --short HEAD)
[[ -z $(git status --porcelain --untracked-files=no) ]] || commit=$commit-dirty
bindir=target/runbin-$commit
mkdir -p "$bindir"
cp target/debug/trmrl target/debug/trmrl-full scripts/eval-finished.sh "$bindir/"

baseline=$(sed -n 's/^baseline *= *"\(.*\)".*/\1/p' "$config")
reference=$(sed -n 's/^reference *= *"\(.*\)".*/\1/p' "$config")

# setsid makes each command its own session and scheduling autogroup (Linux's sched_autogroup),
# where a process's nice value ranks it only within its group; so the group's own priority is
# lowered, which lets a session's builds and tests take the cores first.
detach() {
    local log=$1
    shift
    if [[ -n ${DRY:-} ]]; then
        echo "would run: $* > $log"
        return
    fi
    (setsid nohup bash -c 'echo 19 > /proc/self/autogroup 2>/dev/null || renice -n 19 -p $$ > /dev/null; exec "$@"' \
        detach "$@" >> "$log" 2>&1 < /dev/null &)
    echo "started: $* (log $log)"
}

if [[ $# -eq 0 ]]; then
    detach "$out/compare.log" "$bindir/trmrl" compare --config "$config" --out "$out" --jobs 2
else
    for k in "$@"; do
        detach "$out/job$k.log" "$bindir/trmrl" compare --config "$config" --out "$out" --run-job "$k" --quiet
    done
fi
detach "$out/eval-finished.log" bash -c \
    'while true; do "$0/eval-finished.sh" "$0/trmrl" "$1" "$2" "$3"; sleep 600; done' \
    "$bindir" "$out" "$baseline" "$reference"
