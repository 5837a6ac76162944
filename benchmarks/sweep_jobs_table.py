"""The finished episodes of a sweep that is still running (or was stopped), as tables.

    python benchmarks/sweep_jobs_table.py benchmarks/reproduce_full/episodes --param n_mt

``uavopt sweep`` and ``uavopt reproduce`` write each finished episode to its own JSON
file under ``FOLDER/jobs/<param>=<value>/`` and their CSVs and figures only when the
whole sweep is done. This reads the episode files there are and prints, for ``--param``,
one table per column (``--cols``): per value and method the mean over the seeds found,
with the number of seeds in brackets, so a partial sweep can be read and nothing is
claimed for what has not run.
"""

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", help="the sweep's episode folder (holding jobs/)")
    p.add_argument("--param", required=True, help="the swept parameter, e.g. n_mt")
    p.add_argument("--cols", default="latency,similarity,energy,cost,return")
    args = p.parse_args()
    files = sorted((Path(args.folder) / "jobs").glob(f"{args.param}=*/*.json"))
    if not files:
        sys.exit(f"no finished episodes of {args.param} under {args.folder}/jobs")
    got: dict[tuple[float, str], list[dict]] = defaultdict(list)
    methods: list[str] = []
    for f in files:
        row = json.loads(f.read_text())
        got[float(row["value"]), row["method"]].append(row)
        if row["method"] not in methods:
            methods.append(row["method"])
    values = sorted({v for v, _ in got})
    for col in args.cols.split(","):
        print(f"\n{col}, mean over seeds (seeds found)\n")
        print(f"| {args.param} | " + " | ".join(methods) + " |")
        print("|---" * (1 + len(methods)) + "|")
        for v in values:
            cells = []
            for m in methods:
                rows = got.get((v, m), [])
                mean = np.mean([r[col] for r in rows]) if rows else None
                cells.append(f"{mean:.4g} ({len(rows)})" if rows else "-")
            print(f"| {v:g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
