"""Learning curves of every registered algorithm over several seeds, and their table.

    python benchmarks/rl_curves.py run  --steps 30000 --seeds 0-2 --out runs/cmp
    python benchmarks/rl_curves.py table --out runs/cmp [--png curves.png] [--at 100000]

``run`` trains each (algorithm, seed) pair in turn with ``python -m rl train`` (the
same code as ``uavopt train``; finished runs are skipped, interrupted ones resume
from their checkpoint). Several workers can share one ``--out``: a worker claims a
run folder by creating its ``worker.lock`` (atomically, holding its PID) and skips a
folder whose lock names a live process; a lock left by a dead worker is taken over. Every
algorithm gets the same budget and the same defaults.
``table`` prints, per algorithm, the mean ± std over seeds of the last evaluation
(return, latency, energy, similarity, violations on the fixed evaluation seeds) as
a Markdown table with the plateau of :mod:`rl.curves` (mean over seeds of the
transitions and wall minutes at which each run first covers 90 % of the way from its
first evaluation to the mean of its last three, and the share of later evaluations
that stay there), and plots the evaluation return against transitions.
"""

import argparse
import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rl.config import ALGORITHMS  # noqa: E402
from rl.curves import plateau  # noqa: E402
from uavopt.io import parse_seeds  # noqa: E402

COLS = ["return", "latency", "energy", "similarity", "violations"]


def _run_dir(out: Path, algo: str, seed: int) -> Path:
    return out / f"{algo}_calibrated-v1_seed{seed}"


LOCK = "worker.lock"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _claim(folder: Path) -> bool:
    """Create ``folder/worker.lock`` holding this PID; False if a live worker holds it.

    A lock whose PID is dead is renamed away (atomic: of two workers taking it
    over, one rename succeeds) and the claim is tried again.
    """
    folder.mkdir(parents=True, exist_ok=True)
    lock = folder / LOCK
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(lock.read_text() or 0)
            except (FileNotFoundError, ValueError):
                pid = 0
            if pid and _alive(pid):
                return False
            try:
                os.rename(lock, folder / f"{LOCK}.stale.{os.getpid()}")
            except FileNotFoundError:
                pass  # another worker took it over first: try again
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        return True
    return False


def run(args: argparse.Namespace) -> None:
    out = Path(args.out)
    for seed in parse_seeds(args.seeds):
        for algo in args.algos.split(","):
            folder = _run_dir(out, algo, seed)
            if (folder / "policy.pt").exists():
                continue
            if not _claim(folder):
                print(f"skip {folder.name}: another worker is on it", flush=True)
                continue
            try:
                cmd = [sys.executable, "-m", "rl", "train", "--algo", algo, "--seed", str(seed)]
                cmd += ["--steps", str(args.steps), "--eval-every", str(args.eval_every)]
                cmd += ["--checkpoint-every", str(args.eval_every), "--out", str(out), "--quiet"]
                print(" ".join(cmd[1:]), flush=True)
                subprocess.run(cmd, cwd=ROOT, check=True)
            finally:
                (folder / LOCK).unlink(missing_ok=True)


def _read(p: Path) -> list[dict[str, float]]:
    with open(p) as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def table(args: argparse.Namespace) -> None:
    out = Path(args.out)
    curves: dict[str, list[list[dict[str, float]]]] = {}
    for algo in ALGORITHMS:
        runs = sorted(out.glob(f"{algo}_calibrated-v1_seed*"))
        rows = [_read(r / "eval.csv") for r in runs if (r / "policy.pt").exists()]
        if args.at is not None:  # the same runs cut at a common budget
            rows = [[e for e in r if e["env_steps"] <= args.at] for r in rows]
            rows = [r for r in rows if r and r[-1]["env_steps"] == args.at]
        if rows:
            curves[algo] = rows
    heads = ["plateau at", "plateau wall [min]", "stable"]
    print("| algorithm | seeds | transitions | wall [min] | " + " | ".join(COLS + heads) + " |")
    print("|---" * (4 + len(COLS) + len(heads)) + "|")
    for algo, rows in curves.items():
        last = [r[-1] for r in rows]
        cells = []
        for c in COLS:
            v = np.array([r[c] for r in last])
            cells.append(f"{v.mean():.4g} ± {v.std():.2g}")
        if all(len(r) > 3 for r in rows):
            pl = [plateau(r) for r in rows]
            cells += [
                f"{np.mean([p.env_steps for p in pl]):.0f}",
                f"{np.mean([p.wall_s for p in pl]) / 60:.1f}",
                f"{np.mean([p.stable for p in pl]):.2f}",
            ]
        else:
            cells += ["-"] * len(heads)
        wall = np.mean([r["wall_s"] for r in last]) / 60
        steps = int(last[0]["env_steps"])
        print(f"| {algo} | {len(rows)} | {steps} | {wall:.1f} | " + " | ".join(cells) + " |")
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7.5, 4.5))
        for algo, rows in curves.items():
            n = min(len(r) for r in rows)
            x = [r["env_steps"] for r in rows[0][:n]]
            y = np.array([[r["return"] for r in run[:n]] for run in rows])
            (line,) = ax.plot(x, y.mean(0), label=f"{algo} ({len(rows)} seeds)")
            ax.fill_between(x, y.min(0), y.max(0), color=line.get_color(), alpha=0.15)
        ax.set(xlabel="transitions", ylabel="evaluation return (mean, min-max band)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.png, dpi=110)
        print(f"wrote {args.png}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--steps", type=int, default=30_000)
    r.add_argument("--eval-every", type=int, default=5_000)
    r.add_argument("--seeds", default="0-2")
    r.add_argument("--algos", default=",".join(ALGORITHMS))
    r.add_argument("--out", default="runs/cmp")
    r.set_defaults(func=run)
    t = sub.add_parser("table")
    t.add_argument("--out", default="runs/cmp")
    t.add_argument("--png")
    t.add_argument(
        "--at",
        type=int,
        help="cut every curve at this many transitions (runs that did not reach it are "
        "left out); a longer run's first N transitions are those of an N-transition run",
    )
    t.set_defaults(func=table)
    args = p.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
