"""A sweep's episodes as one table, and one policy's paired differences against others.

    python benchmarks/grid_table.py \\
        benchmarks/results/sweep_grid/calibrated-v1_sweep_cc76e2a8.csv \\
        --policy han-matd3-randomized-v2 --against kmeans,kmeans-high,han-matd3-randomized-v1

Reads the per-episode CSV of ``uavopt sweep`` (one row per point, method and seed) and
prints, per point, each method's mean return and Σ C(t) over the seeds; then, over every
(point, seed) pair where both ran, ``--policy`` minus each ``--against`` method: the mean
difference of the return and of Σ C (lower Σ C is better), how many pairs it is ahead
in, and the p of a one-sample t-test of the differences against zero.
"""

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def read_rows(path: str | Path) -> list[dict[str, str]]:
    """The rows of a sweep's per-episode CSV."""
    with open(path) as f:
        return list(csv.DictReader(f))


def point_table(rows: list[dict[str, str]], methods: list[str]) -> str:
    """Markdown: per (param, value) point, each method's mean return / Σ C over seeds."""
    ep = {(r["param"], r["value"], r["method"], r["seed"]): r for r in rows}
    points = sorted({(r["param"], r["value"]) for r in rows}, key=lambda x: (x[0], float(x[1])))
    seeds = sorted({r["seed"] for r in rows}, key=int)
    lines = ["| param | value | " + " | ".join(f"`{m}`" for m in methods) + " |"]
    lines.append("|---" * (2 + len(methods)) + "|")
    for param, value in points:
        cells = []
        for m in methods:
            got = [ep[param, value, m, s] for s in seeds if (param, value, m, s) in ep]
            if not got:
                cells.append("-")
                continue
            ret = np.mean([float(r["return"]) for r in got])
            cost = np.mean([float(r["cost"]) for r in got])
            cells.append(f"{ret:.2f} / {cost:.2f}")
        lines.append(f"| {param} | {float(value):g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired_table(rows: list[dict[str, str]], policy: str, against: list[str]) -> str:
    """Markdown: ``policy`` minus each of ``against`` over the (point, seed) pairs where
    both ran: mean differences of the return and Σ C, pairs ahead, t-test p values."""
    from scipy import stats

    ep = {(r["param"], r["value"], r["method"], r["seed"]): r for r in rows}
    diff: dict[tuple[str, str], list[float]] = defaultdict(list)
    for (param, value, method, seed), mine in ep.items():
        if method != policy:
            continue
        for m in against:
            other = ep.get((param, value, m, seed))
            if other is not None:
                for col in ("return", "cost"):
                    diff[m, col].append(float(mine[col]) - float(other[col]))
    heads = ["pairs", "return diff", "ahead in return", "Σ C diff", "lower Σ C in"]
    lines = ["| against | " + " | ".join([*heads, "p (return)", "p (Σ C)"]) + " |"]
    lines.append("|---" * 8 + "|")
    for m in against:
        r, c = np.array(diff[m, "return"]), np.array(diff[m, "cost"])
        lines.append(
            f"| `{m}` | {len(r)} | {r.mean():+.3f} | {int((r > 1e-9).sum())} | {c.mean():+.3f} | "
            f"{int((c < -1e-9).sum())} | {stats.ttest_1samp(r, 0).pvalue:.2g} | "
            f"{stats.ttest_1samp(c, 0).pvalue:.2g} |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("csv", help="a sweep's per-episode CSV")
    p.add_argument("--policy", required=True)
    p.add_argument("--against", required=True, help="comma-separated methods")
    args = p.parse_args()
    rows = read_rows(args.csv)
    against = args.against.split(",")
    methods = [*against, args.policy]
    present = {r["method"] for r in rows}
    missing = [m for m in methods if m not in present]
    if missing:
        sys.exit(f"not in {args.csv}: {', '.join(missing)}; it has {', '.join(sorted(present))}")
    print("mean return / Σ C over the seeds:\n")
    print(point_table(rows, methods))
    print(f"\n{args.policy} minus each method over the (point, seed) pairs:\n")
    print(paired_table(rows, args.policy, against))


if __name__ == "__main__":
    main()
