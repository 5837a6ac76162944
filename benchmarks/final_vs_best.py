"""The selected policy (``best.pt``) against the run's last one (``policy.pt``) on the
unseen test seeds, with the altitude each flies at (RESULTS.md §13).

    python benchmarks/final_vs_best.py --algos matd3,maddpg,masac --runs runs/cmp20k \\
        --done benchmarks/rl_outputs/cmp20k --out benchmarks/rl_outputs/cmp20k/final_vs_best

``best.pt`` is the actor of the run's best evaluation on the training evaluation seeds
1000-1002 (its ``test.csv`` in ``--done`` holds its test episodes); ``policy.pt`` is
the actor at the end of the run. Each run's last policy is evaluated on ``--test-seeds``
(one torch thread, as ``test.csv`` is) into ``--out/<run>.csv`` (atomically; runs with a
CSV there are skipped, so an interrupted pass resumes), with the mean altitude after
slot 20 per episode. The table: per algorithm, the mean over training seeds of Σ C
and the return of both policies, the altitudes, and the paired difference
(last - selected) with its 95 % half-width.
"""

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from uavopt.io import parse_seeds, write_csv  # noqa: E402
from uavopt.rollout import ci95, run_episode  # noqa: E402

SCENARIO = "calibrated-v1"


def evaluate(path: Path, seeds: list[int]) -> list[dict[str, float]]:
    """``path``'s policy on ``seeds``: the episode summary and the mean altitude [m]
    of the UAVs after slot 20, one row per seed."""
    from rl.policy import load_policy

    sc = uavopt.load_scenario(SCENARIO)
    pol = load_policy(path)
    rows = []
    for s in seeds:
        ep = run_episode(sc, pol, s, record=True)  # resets the policy first
        rows.append({"seed": s, **ep.summary, "altitude": float(ep.uav_path[21:, :, 2].mean())})
    return rows


def mean_of(rows: list[dict[str, str]], col: str) -> float:
    return float(np.mean([float(r[col]) for r in rows]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", default="han-matd3,matd3,maddpg,masac")
    p.add_argument("--preset", default="uavopt-v6")
    p.add_argument("--seeds", default="0-4", help="training seeds")
    p.add_argument("--test-seeds", default="0-4")
    p.add_argument("--runs", default="runs/cmp20k", help="run folders (with the .pt files)")
    p.add_argument("--done", default="benchmarks/rl_outputs/cmp20k", help="their test.csv")
    p.add_argument("--out", default="benchmarks/rl_outputs/cmp20k/final_vs_best")
    args = p.parse_args()
    seeds, tests = parse_seeds(args.seeds), parse_seeds(args.test_seeds)
    import torch

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("| algorithm | seeds | Σ C selected | Σ C last | last - selected | return selected "
          "| return last | altitude selected [m] | altitude last [m] |")  # fmt: skip
    print("|---" * 9 + "|")
    for algo in args.algos.split(","):
        sel, last = [], []
        for seed in seeds:
            name = f"{algo}_{args.preset}_{SCENARIO}_seed{seed}"
            run, done = Path(args.runs) / name, Path(args.done) / name
            test = done / "test.csv" if (done / "test.csv").exists() else run / "test.csv"
            if not test.exists():
                print(f"skip {name}: not tested", file=sys.stderr)
                continue
            csv_last, csv_sel = out / f"{name}.csv", out / f"{name}.best.csv"
            for path, pt in ((csv_last, "policy.pt"), (csv_sel, "best.pt")):
                if not path.exists():
                    if not (run / pt).exists():
                        sys.exit(f"{run / pt} is missing: train the run here first")
                    write_csv(path, evaluate(run / pt, tests))
            with open(test) as f:
                recorded = list(csv.DictReader(f))
            with open(csv_sel) as f:
                s_rows = list(csv.DictReader(f))
            # the selected policy evaluated here must be the one test.csv recorded
            if abs(mean_of(s_rows, "return") - mean_of(recorded, "return")) > 1e-6:
                sys.exit(f"{name}: best.pt no longer gives its test.csv (another run?)")
            with open(csv_last) as f:
                sel.append(s_rows)
                last.append(list(csv.DictReader(f)))
        if not sel:
            continue
        c_s = np.array([mean_of(r, "cost") for r in sel])
        c_l = np.array([mean_of(r, "cost") for r in last])
        cells = [
            f"{c_s.mean():.3f}",
            f"{c_l.mean():.3f}",
            f"{(c_l - c_s).mean():+.3f} ± {ci95(c_l - c_s):.2g}",
            f"{np.mean([mean_of(r, 'return') for r in sel]):.3f}",
            f"{np.mean([mean_of(r, 'return') for r in last]):.3f}",
            f"{np.mean([mean_of(r, 'altitude') for r in sel]):.1f}",
            f"{np.mean([mean_of(r, 'altitude') for r in last]):.1f}",
        ]
        print(f"| {algo} | {len(sel)} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
