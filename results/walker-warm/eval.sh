#!/usr/bin/env bash
# Session 24: paired evaluations of the continuations at 522k, and of the slope+foot oracle at 462k.
set -euo pipefail
cd /work/main
B=target/runbin24/trmrl
W=runs/walker-warm
SF=runs/walker-warm-sf/sac-oracle-s2
$B eval $W/sac-multitask-s2 --seed 1 --against results/walker-walks/sac-multitask-s2 --against $W/at462k/sac-multitask-s2 > $W/sac-multitask-s2.eval.txt 2>&1
$B eval $W/sac-oracle-s2 --seed 1 --against $W/sac-multitask-s2 --against results/walker-walks/sac-multitask-s2 --against $W/at462k/sac-oracle-s2 > $W/sac-oracle-s2.eval.txt 2>&1
$B eval $W/sac-oracle-s2 --seed 1 --oracle-scale 0 --against $W/sac-oracle-s2 --against $W/sac-multitask-s2 > $W/sac-oracle-s2.eval-scale0.txt 2>&1
$B eval $W/sac-multitask-s2 --seed 1 --tasks train --max-tasks 30 > $W/sac-multitask-s2.eval-train.txt 2>&1
$B eval $W/sac-oracle-s2 --seed 1 --tasks train --max-tasks 30 --against $W/sac-multitask-s2 > $W/sac-oracle-s2.eval-train.txt 2>&1
echo done > $W/eval2.done
