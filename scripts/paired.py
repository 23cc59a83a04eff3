#!/usr/bin/env python3
"""Paired held-out differences between two evaluated runs, from their eval-test.csv files
(written by `trmrl eval`), without evaluating again.

    scripts/paired.py A/eval-test.csv B/eval-test.csv [MODE_A [MODE_B]]

MODE is a value of the `mode` column: `adapted` (the default: the meta-test's episodes 1-3)
or `zero` (the policy at z = 0). For each task both files hold, the script takes the last
episode, the mean of the episodes and the first episode of A and of B, and prints the mean
of A - B over the tasks, its standard error (stdev / sqrt(n)) and on how many tasks A is
higher. `trmrl eval A --against B` prints the same pairs for a fresh evaluation of A.
"""
import csv
import math
import sys
from collections import defaultdict


def load(path, mode):
    episodes = defaultdict(dict)
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row["mode"] == mode:
                episodes[row["task"]][int(row["episode"])] = float(row["return"])
    if not episodes:
        sys.exit(f"paired.py: {path} has no rows with mode '{mode}'")
    return episodes


def main():
    if len(sys.argv) not in (3, 4, 5):
        sys.exit(__doc__.strip().splitlines()[3].strip())
    mode_a = sys.argv[3] if len(sys.argv) > 3 else "adapted"
    mode_b = sys.argv[4] if len(sys.argv) > 4 else mode_a
    a, b = load(sys.argv[1], mode_a), load(sys.argv[2], mode_b)
    tasks = sorted(set(a) & set(b))
    if len(tasks) < 2:
        sys.exit("paired.py: the two files share fewer than 2 tasks")
    pick = {
        "last": lambda e: e[max(e)],
        "mean": lambda e: sum(e.values()) / len(e),
        "first": lambda e: e[min(e)],
    }
    for name, f in pick.items():
        d = [f(a[t]) - f(b[t]) for t in tasks]
        n = len(d)
        m = sum(d) / n
        se = math.sqrt(sum((x - m) ** 2 for x in d) / (n - 1) / n)
        higher = sum(x > 0 for x in d)
        print(f"{name:5s} {m:+7.1f} ± {se:4.1f}  (A higher on {higher} of {n} tasks)")


if __name__ == "__main__":
    main()
