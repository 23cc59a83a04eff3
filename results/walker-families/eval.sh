#!/usr/bin/env bash
# Session 25: paired evaluations of a family's two warm-start continuations (task-blind and
# oracle) of its source, on the 30 test tasks and on 30 of the training tasks, and of the
# oracle with its inputs zeroed. Every eval uses --seed 1, as every walker run, so all start
# from the same resets. Usage: eval.sh BIN SOURCE BLIND ORACLE (run directories).
set -euo pipefail
cd "$(dirname "$0")/../.."
B=${1:?usage: eval.sh BIN SOURCE BLIND ORACLE}
S=${2:?}
W=${3:?}
O=${4:?}
[[ -f $S/eval-test.csv ]] || $B eval $S --seed 1 > $S.eval.txt 2>&1
$B eval $W --seed 1 --against $S > $W.eval.txt 2>&1
$B eval $O --seed 1 --against $W --against $S > $O.eval.txt 2>&1
$B eval $O --seed 1 --oracle-scale 0 --against $O --against $W > $O.eval-scale0.txt 2>&1
$B eval $W --seed 1 --tasks train --max-tasks 30 > $W.eval-train.txt 2>&1
$B eval $O --seed 1 --tasks train --max-tasks 30 --against $W > $O.eval-train.txt 2>&1
echo done > $O.eval.done
