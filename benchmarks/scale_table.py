"""The from-scratch learners at scale, several training seeds each, tested on unseen
seeds paired against ``kmeans-high``: the runs and their table.

    python benchmarks/scale_table.py run [--algos han-matd3,matd3,maddpg,masac,mappo] \\
        [--seeds 0-4] [--steps 300000] [--algo-set KEY=VALUE ...] [--test-seeds 5000-5019]
    python benchmarks/scale_table.py table [--markdown]

``run`` trains every (algorithm, seed) with ``uavopt train-scale`` (preset
``scratch-v1``, no heuristic prior; ``--algo-set`` applies to every algorithm alike,
except fields an on-policy learner does not read, named by ``--off-policy-set``),
into ``--out`` (checkpoints, not committed), then plays the selected (``best.pt``)
and the last (``policy.pt``) policy on ``--test-seeds``, which neither training nor
selection saw, and writes each run's ``eval.csv``, ``record.json`` and ``test.csv``
to ``--done`` (committed). Runs found in ``--done`` are skipped and a stopped run
resumes from its checkpoint, so a second worker started beside the first (each
takes the runs no other holds, by a lock folder per run) and a fresh checkout
continue the rest. ``kmeans-high`` is played once on the same seeds.

``table`` prints, per algorithm and for the selected and the last policy: the
training seeds done, the mean over test seeds of each test seed's mean over
training seeds of return, Σ C and δ_th misses, and the paired difference in Σ C
against ``kmeans-high`` on the same test seed (mean, 95 % t-interval, test seeds
ahead / behind, sign test and paired t-test p).
"""

import argparse
import csv
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rl.scale_config import OFF_POLICY_FIELDS  # noqa: E402
from uavopt.clitools import fail  # noqa: E402
from uavopt.io import atomic_write_text, format_table, parse_seeds, write_csv  # noqa: E402

REFERENCE = "kmeans-high"
KEYS = ("return", "cost", "v_semantic", "sem_ok", "similarity", "violations")


def _rows(path: Path) -> list[dict[str, Any]]:
    with open(path) as f:
        return [
            {k: (float(v) if k != "policy" else v) for k, v in r.items()} for r in csv.DictReader(f)
        ]


def _test(sc: Any, policy: Any, seeds: list[int], horizon: int | None) -> list[dict[str, Any]]:
    from rl.policy import evaluate_policy

    rows = evaluate_policy(sc, policy, seeds, horizon)
    return [{"seed": r["seed"], **{k: r[k] for k in KEYS}} for r in rows]


def cmd_run(a: argparse.Namespace) -> None:
    import uavopt
    from rl.policy import load_policy

    sc = uavopt.load_scenario(a.scenario)
    tests = parse_seeds(a.test_seeds)
    done, out = Path(a.done), Path(a.out)
    done.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    ref = done / f"{REFERENCE}_test.csv"
    if not ref.exists():
        rows = _test(sc, uavopt.policies.POLICIES[REFERENCE], tests, a.test_horizon)
        write_csv(ref, [{"policy": REFERENCE, **r} for r in rows])
    for algo in a.algos.split(","):
        for seed in parse_seeds(a.seeds):
            # one lock per run folder, named as train-scale names it
            lock = out / f".lock_{_run_name(a, algo, seed)}"
            try:
                lock.mkdir()
            except FileExistsError:  # another worker has it, or a stopped one left it
                print(f"skipped {algo} seed {seed}: {lock} is held (remove it if no worker runs)")
                continue
            try:
                _one(a, sc, algo, seed, tests, load_policy)
            finally:
                lock.rmdir()


def _train_cmd(a: argparse.Namespace, algo: str, seed: int) -> list[str]:
    """The ``uavopt train-scale`` command of one run (an on-policy learner without
    the off-policy settings and flags, which it refuses)."""
    on_policy = algo in ("mappo", "ippo", "han-mappo", "han-ippo")
    sets = [*(a.algo_set or []), *([] if on_policy else (a.off_policy_set or []))]
    flags = a.train_flags.split()
    if on_policy:  # the off-policy collection's flags, which train-scale refuses for PPO
        drop = {f"--{k.replace('_', '-')}" for k in OFF_POLICY_FIELDS}
        flags = [f for i, f in enumerate(flags)  # each such flag and the value after it
                 if f not in drop and (i == 0 or flags[i - 1] not in drop)]  # fmt: skip
    cmd = [
        sys.executable,
        "-m",
        "uavopt.cli",
        "train-scale",
        "--scenario",
        a.scenario,
        "--algo",
        algo,
        "--seed",
        str(seed),
        "--steps",
        str(a.steps),
        "--out",
        a.out,
        "--quiet",
        *flags,
        *[x for s in sets for x in ("--algo-set", s)],
    ]
    return cmd


def _run_name(a: argparse.Namespace, algo: str, seed: int) -> str:
    """The run folder's name that train-scale gives these settings (``--print-run``)."""
    res = subprocess.run([*_train_cmd(a, algo, seed), "--print-run"], cwd=ROOT,
                         capture_output=True, text=True)  # fmt: skip
    if res.returncode != 0:
        fail(f"train-scale --algo {algo} --seed {seed}:\n{res.stderr[-2000:]}")
    return Path(res.stdout.strip().splitlines()[-1]).name


def _one(a: argparse.Namespace, sc: Any, algo: str, seed: int, tests: list[int], load: Any):
    cmd = _train_cmd(a, algo, seed)
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if res.returncode != 0:
        fail(f"train-scale --algo {algo} --seed {seed} failed:\n{res.stderr[-2000:]}")
    wrote = [ln for ln in res.stdout.splitlines() if ln.startswith("wrote ")]
    run = Path(wrote[-1].split()[1]).parent
    target = Path(a.done) / run.name
    if (target / "test.csv").exists():
        return
    rows = []
    for which, file in (("selected", "best.pt"), ("last", "policy.pt")):
        policy = load(str(run / file))
        rows += [{"policy": which, **r} for r in _test(sc, policy, tests, a.test_horizon)]
    target.mkdir(parents=True, exist_ok=True)
    for name in ("eval.csv", "record.json", "curve.png"):
        if (run / name).exists():
            shutil.copy(run / name, target / name)
    write_csv(target / "test.csv", rows)
    atomic_write_text(target / "command.txt", " ".join(cmd[2:]) + "\n")
    print(f"{run.name}: tested on {len(tests)} seeds -> {target}")


def summarize(done: Path) -> list[dict[str, Any]]:
    """One row per (algorithm and settings, selected/last), paired against the
    reference on each test seed (module doc)."""
    from scipy import stats

    from uavopt.rollout import ci95

    ref = {int(r["seed"]): r for r in _rows(done / f"{REFERENCE}_test.csv")}
    groups: dict[str, list[Path]] = {}
    for test in sorted(done.glob("*/test.csv")):
        name = test.parent.name
        groups.setdefault(name.rsplit("_seed", 1)[0], []).append(test)
    out = []
    for group, files in groups.items():
        for which in ("selected", "last"):
            per_seed: dict[int, list[dict[str, Any]]] = {}
            for f in files:
                for r in _rows(f):
                    if r["policy"] == which:
                        per_seed.setdefault(int(r["seed"]), []).append(r)
            seeds = sorted(per_seed)
            mean = {
                k: np.array([np.mean([r[k] for r in per_seed[s]]) for s in seeds]) for k in KEYS
            }
            d = mean["cost"] - np.array([ref[s]["cost"] for s in seeds])
            ahead, behind = int((d < 0).sum()), int((d > 0).sum())
            p_sign = stats.binomtest(ahead, ahead + behind).pvalue if ahead + behind else 1.0
            p_t = float(stats.ttest_1samp(d, 0.0).pvalue) if len(d) > 1 else float("nan")
            out.append(
                {
                    "learner": group,
                    "policy": which,
                    "training seeds": len(files),
                    "test seeds": len(seeds),
                    "return": float(mean["return"].mean()),
                    "Σ C": float(mean["cost"].mean()),
                    "δ misses": float(mean["v_semantic"].mean()),
                    "Δ Σ C": float(d.mean()),
                    "± 95 %": ci95(d) if len(d) > 1 else np.nan,
                    "ahead / behind": f"{ahead} / {behind}",
                    "p sign": float(p_sign),
                    "p t": p_t,
                }
            )
    r = [ref[s] for s in sorted(ref)]
    out.append(
        {
            "learner": REFERENCE,
            "policy": "-",
            "training seeds": 0,
            "test seeds": len(r),
            "return": float(np.mean([x["return"] for x in r])),
            "Σ C": float(np.mean([x["cost"] for x in r])),
            "δ misses": float(np.mean([x["v_semantic"] for x in r])),
            "Δ Σ C": np.nan,
            "± 95 %": np.nan,
            "ahead / behind": "-",
            "p sign": np.nan,
            "p t": np.nan,
        }
    )
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train and test every (algorithm, seed) not done yet")
    r.add_argument("--algos", default="han-matd3,matd3,maddpg,masac,mappo")
    r.add_argument("--seeds", default="0-4", help="training seeds (default 0-4)")
    r.add_argument("--steps", type=int, default=300_000, help="transitions per run")
    r.add_argument("--scenario", default="calibrated-v1")
    r.add_argument("--algo-set", action="append", help="KEY=VALUE for every algorithm")
    r.add_argument(
        "--off-policy-set",
        action="append",
        help="KEY=VALUE for the off-policy algorithms only (e.g. known_cost=true)",
    )
    r.add_argument("--train-flags", default="", help="more train-scale flags, one string")
    r.add_argument("--test-seeds", default="5000-5019", help="unseen test seeds")
    r.add_argument("--test-horizon", type=int, default=None, help="test slots (default T)")
    r.add_argument("--out", default="runs/scale-table", help="run folders (checkpoints)")
    r.add_argument("--done", default="benchmarks/results/scale-table", help="finished runs")
    t = sub.add_parser("table", help="the table of the finished runs")
    t.add_argument("--done", default="benchmarks/results/scale-table")
    t.add_argument("--markdown", action="store_true")
    a = p.parse_args(argv)
    if a.cmd == "run":
        cmd_run(a)
        return
    done = Path(a.done)
    if not (done / f"{REFERENCE}_test.csv").exists():
        fail(f"--done: {done} holds no finished runs (run `scale_table.py run` first)")
    print(format_table(summarize(done), markdown=a.markdown))


if __name__ == "__main__":
    main()
