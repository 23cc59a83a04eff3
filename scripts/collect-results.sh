#!/usr/bin/env bash
# Copies the small files of meta-RL run directories (not the checkpoints) into a results folder
# that is committed, keeping the layout:
#   scripts/collect-results.sh runs/walker-compare results/walker-compare
# copies compare.{toml,png}, thresholds.csv, runs.csv, diagnostics.csv, heldout.csv and, for every run directory below SRC,
# config.toml, progress.csv, evals.csv, summary.json, curve.png, diagnostics.png, eval-*, contrast-*,
# crossed-* and specialists-* files.
set -euo pipefail
src=${1:?usage: collect-results.sh SRC DST}
dst=${2:?usage: collect-results.sh SRC DST}
mkdir -p "$dst"
for f in compare.toml compare.png thresholds.csv runs.csv diagnostics.csv heldout.csv; do
  [[ -f "$src/$f" ]] && cp "$src/$f" "$dst/"
done
for run in "$src"/*/; do
  [[ -f "$run/config.toml" ]] || continue
  name=$(basename "$run")
  mkdir -p "$dst/$name"
  for f in config.toml progress.csv evals.csv summary.json curve.png diagnostics.png "$run"/eval-* "$run"/contrast-* "$run"/crossed-* "$run"/specialists-*; do
    f=$(basename "$f")
    [[ -f "$run/$f" ]] && cp "$run/$f" "$dst/$name/"
  done
done
echo "copied $(find "$dst" -type f | wc -l) files into $dst"
