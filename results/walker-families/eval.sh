#!/usr/bin/env bash
# Session 25: paired evaluations of a family's two warm-start continuations (task-blind and
# oracle, runs/walker-FAMILY-warm/*-s0), on the 30 test tasks and on 30 of the training
# tasks, and of the oracle with its inputs zeroed. Every eval uses --seed 1, as every walker
# run, so all start from the same resets. Usage: eval.sh FAMILY BIN (BIN: a trmrl binary).
set -euo pipefail
cd "$(dirname "$0")/../.."
family=${1:?usage: eval.sh FAMILY BIN}
B=${2:?usage: eval.sh FAMILY BIN}
W=runs/walker-$family-warm
S=runs/walker-$family/sac-multitask-s0
[[ -f $S/eval-test.csv ]] || $B eval $S --seed 1 > $S.eval.txt 2>&1
$B eval $W/sac-multitask-s0 --seed 1 --against $S > $W/sac-multitask-s0.eval.txt 2>&1
$B eval $W/sac-oracle-s0 --seed 1 --against $W/sac-multitask-s0 --against $S > $W/sac-oracle-s0.eval.txt 2>&1
$B eval $W/sac-oracle-s0 --seed 1 --oracle-scale 0 --against $W/sac-oracle-s0 --against $W/sac-multitask-s0 > $W/sac-oracle-s0.eval-scale0.txt 2>&1
$B eval $W/sac-multitask-s0 --seed 1 --tasks train --max-tasks 30 > $W/sac-multitask-s0.eval-train.txt 2>&1
$B eval $W/sac-oracle-s0 --seed 1 --tasks train --max-tasks 30 --against $W/sac-multitask-s0 > $W/sac-oracle-s0.eval-train.txt 2>&1
echo done > $W/eval.done
