#!/usr/bin/env bash
set -euo pipefail
cd /work/main
B=target/runbin24/trmrl
W=runs/walker-warm
SF=runs/walker-warm-sf/sac-oracle-s2
$B eval $SF --seed 1 --against $W/at462k/sac-multitask-s2 --against $W/at462k/sac-oracle-s2 --against results/walker-walks/sac-multitask-s2 > $SF.eval.txt 2>&1
$B eval $SF --seed 1 --oracle-scale 0 --against $SF --against $W/at462k/sac-multitask-s2 > $SF.eval-scale0.txt 2>&1
$B eval $SF --seed 1 --tasks train --max-tasks 30 --against $W/at462k/sac-multitask-s2 > $SF.eval-train.txt 2>&1
echo done > runs/walker-warm-sf/eval.done
