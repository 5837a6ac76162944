"""Learning curves of the registered algorithms over several seeds, tested on unseen
seeds, and their table.

    python benchmarks/rl_curves.py run  --steps 100000 --seeds 0-4 --out runs/cmp
    python benchmarks/rl_curves.py table --out runs/cmp [--png curves.png] [--at 100000]
    python benchmarks/rl_curves.py test RUN_FOLDER [--test-seeds 0-4]   # redo a test.csv
    python benchmarks/rl_curves.py test RUN_FOLDER --completion exact [--done DIR]
    python benchmarks/rl_curves.py exact --algos slot-han-matd3 --seeds 0-4 --out runs/cmp

``run`` trains each (algorithm, seed) pair in turn (skipping those tested already,
in ``--out`` or in the committed outputs of ``--done``) with ``python -m rl train`` (the
same code as ``uavopt train``, under ``--preset``; finished runs are skipped,
interrupted ones resume from their checkpoint), then evaluates the run's
``best.pt`` (the actor of its best evaluation on the training evaluation seeds
1000-1002) on the unseen ``--test-seeds`` and writes ``test.csv`` (atomically) in
the run folder. Several workers can share one ``--out``: a worker claims a run
folder by creating its ``worker.lock`` (atomically, holding its PID) and skips a
folder whose lock names a live process; a lock left by a dead worker is taken over.
Every algorithm gets the same budget and the same preset.

``table`` prints, per algorithm, the mean and the 95 % confidence half-width
(Student t over seeds) of the last evaluation and of the selected policy on the
test seeds, the heuristics on the same test seeds, the plateau of
:mod:`rl.curves`, and Welch's t-test of each algorithm's test return against
HAN-MATD3's; it plots the evaluation return against transitions (mean and the
min-max band over seeds).

``test --completion exact`` evaluates a slot hybrid's ``best.pt`` with MPC's exact
per-slot completion instead of its training (greedy) one and writes
``test_exact.csv`` (with ``--done``, also into that folder's copy of the run);
``table`` adds an "ALGO, exact completion" row for an algorithm whose every tested
run has one. ``exact`` does that for each of ``run``'s finished slot-hybrid runs,
shared between workers as ``run`` is.
"""

import argparse
import contextlib
import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rl.config import ALGORITHMS, DEFAULT_PRESET, PRESETS  # noqa: E402
from rl.curves import finished_runs, plateau, plot_curves, read_numbers  # noqa: E402
from uavopt.io import parse_seeds, write_csv  # noqa: E402
from uavopt.rollout import ci95  # noqa: E402

COLS = ["return", "latency", "energy", "similarity", "sem_ok", "violations"]
#: the test table adds Σ_t C(t) per episode (the planners' objective)
TEST_COLS = [*COLS, "cost"]
SCENARIO = "calibrated-v1"


def _run_dir(out: Path, algo: str, preset: str, seed: int) -> Path:
    return out / f"{algo}_{preset}_{SCENARIO}_seed{seed}"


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


#: the test CSV of each completion a slot hybrid is tested with
TEST_CSV = {None: "test.csv", "exact": "test_exact.csv"}


def test_policy(
    folder: Path, seeds: list[int], completion: str | None = None, done: Path | None = None
) -> Path:
    """The run's selected policy (``best.pt``) on unseen seeds -> ``test.csv``, with
    one torch thread (``uavopt evaluate``'s default): the slot hybrid's episodes
    depend on the actor's float rounding through its discrete completions (one
    decision in 200 slots moved between 1 and 2 threads), so the thread count is
    fixed rather than the machine's.

    ``completion="exact"``: a slot hybrid (``allocation = "slot"``) completed by MPC's
    exact slot solve instead of its own -> ``test_exact.csv``; any other policy is
    refused (``SystemExit`` naming the run). ``done``: the folder of committed
    outputs, which gets a copy (atomically) in its folder of the run. Returns the
    CSV written in ``folder``."""
    import dataclasses

    import torch

    import uavopt
    from rl.policy import evaluate_policy, load_policy

    if completion not in TEST_CSV:
        sys.exit(f"--completion: {completion!r}; allowed: exact (or none: the policy's own)")
    torch.set_num_threads(1)
    pol = load_policy(folder / "best.pt")
    if completion is not None:
        if pol.cfg.encoding.allocation != "slot":
            sys.exit(
                f"--completion: {folder.name} is not a slot hybrid "
                f"(allocation={pol.cfg.encoding.allocation!r}, not 'slot')"
            )
        pol.cfg = dataclasses.replace(pol.cfg, slot_completion=completion)
    rows = evaluate_policy(uavopt.load_scenario(SCENARIO), pol, seeds)
    sel = pol.meta.get("selected", {})
    for r in rows:
        r["selected_env_steps"] = sel.get("env_steps")
        if completion is not None:
            r["completion"] = completion
    path = folder / TEST_CSV[completion]
    write_csv(path, rows)
    if done is not None:
        _copy(path, done / folder.name)
    return path


def _copy(src: Path, dest: Path) -> None:
    """Copy the file ``src`` into the folder ``dest`` atomically (written beside, then
    renamed), creating ``dest``."""
    dest.mkdir(parents=True, exist_ok=True)
    tmp = dest / (src.name + ".tmp")
    tmp.write_bytes(src.read_bytes())
    os.replace(tmp, dest / src.name)


#: the outputs of a finished run that are committed (the learning curve and the test
#: episodes; checkpoints and training logs are not)
PUBLISHED = ("eval.csv", "test.csv")


def publish(folder: Path, dest: Path) -> None:
    """Copy a tested run's :data:`PUBLISHED` files into ``dest`` (each atomically:
    written beside, then renamed), ``test.csv`` last, so that a ``dest`` holding
    ``test.csv`` holds the whole run."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in sorted(PUBLISHED, key=lambda n: n == "test.csv"):
        if (folder / name).exists():
            _copy(folder / name, dest)


@contextlib.contextmanager
def _claimed(folder: Path):
    """``with _claimed(folder) as mine``: ``mine`` is whether this worker holds the
    run (:func:`_claim`; when not, it says so on screen), and its lock is released
    when the block ends, however it ends."""
    if not _claim(folder):
        print(f"skip {folder.name}: another worker is on it", flush=True)
        yield False
        return
    try:
        yield True
    finally:
        (folder / LOCK).unlink(missing_ok=True)


def run(args: argparse.Namespace) -> None:
    out = Path(args.out)
    parse_seeds(args.test_seeds)  # a bad --test-seeds fails before any training
    for seed in parse_seeds(args.seeds):
        for algo in args.algos.split(","):
            folder = _run_dir(out, algo, args.preset, seed)
            if (folder / "test.csv").exists():
                continue
            if args.done and (Path(args.done) / folder.name / "test.csv").exists():
                continue  # finished before, its outputs committed there
            with _claimed(folder) as mine:
                if not mine:
                    continue
                if not (folder / "policy.pt").exists():
                    cmd = [sys.executable, "-m", "rl", "train", "--algo", algo]
                    cmd += ["--seed", str(seed), "--preset", args.preset]
                    cmd += ["--steps", str(args.steps), "--eval-every", str(args.eval_every)]
                    cmd += ["--checkpoint-every", str(args.eval_every), "--out", str(out)]
                    cmd += ["--quiet"]
                    print(" ".join(cmd[1:]), flush=True)
                    subprocess.run(cmd, cwd=ROOT, check=True)
                # in a fresh process: a long-lived worker must not mix the modules it
                # imported at its start with ones edited since
                test = [sys.executable, str(Path(__file__).resolve()), "test", str(folder)]
                test += ["--test-seeds", args.test_seeds]
                subprocess.run(test, cwd=ROOT, check=True)
                print(f"tested {folder.name} on seeds {args.test_seeds}", flush=True)
                if args.done:
                    publish(folder, Path(args.done) / folder.name)
                    print(f"copied its outputs to {args.done}/{folder.name}", flush=True)


def exact(args: argparse.Namespace) -> None:
    """``run``'s finished and tested runs (a ``test.csv`` in ``--out`` or ``--done``)
    of the slot hybrids among ``--algos`` (the others are skipped, said on screen)
    completed exactly -> ``test_exact.csv``, each in a fresh process, shared between
    workers by the same locks; runs with a ``test_exact.csv`` in ``--out`` or
    ``--done`` are skipped, and a run not finished yet, or whose ``best.pt`` is gone
    (a fresh checkout), is named and skipped."""
    from rl.config import ConfigError, get_config

    out = Path(args.out)
    algos = []
    for algo in args.algos.split(","):
        try:
            slot = get_config(algo, args.preset).encoding.allocation == "slot"
        except ConfigError as exc:
            sys.exit(f"--algos: {algo}: {exc}")
        if slot:
            algos.append(algo)
        else:
            print(f"skip {algo}: not a slot hybrid", flush=True)
    for seed in parse_seeds(args.seeds):
        for algo in algos:
            folder = _run_dir(out, algo, args.preset, seed)
            done = Path(args.done) / folder.name if args.done else None
            if any((f / TEST_CSV["exact"]).exists() for f in (folder, done) if f):
                continue
            if not any((f / "test.csv").exists() for f in (folder, done) if f):
                print(f"skip {folder.name}: not finished and tested yet", flush=True)
                continue
            if not (folder / "best.pt").exists():
                print(f"skip {folder.name}: no best.pt (not trained here)", flush=True)
                continue
            with _claimed(folder) as mine:
                if not mine:
                    continue
                test = [sys.executable, str(Path(__file__).resolve()), "test", str(folder)]
                test += ["--test-seeds", args.test_seeds, "--completion", "exact"]
                if args.done:
                    test += ["--done", args.done]
                subprocess.run(test, cwd=ROOT, check=True)
                print(f"tested {folder.name} with the exact completion", flush=True)


def _cell(x: np.ndarray) -> str:
    return f"{np.mean(x):.4g} ± {ci95(x):.2g}"


def heuristics(seeds: list[int]) -> dict[str, dict[str, float]]:
    """Mean episode summaries of the heuristics on ``seeds``."""
    import uavopt
    from rl.policy import evaluate_policy

    sc = uavopt.load_scenario(SCENARIO)
    out = {}
    for name, pol in uavopt.policies.POLICIES.items():
        rows = evaluate_policy(sc, pol, seeds)
        out[name] = {c: float(np.mean([r[c] for r in rows])) for c in TEST_COLS}
    return out


def references(folder: str | None, seeds: list[int]) -> dict[str, dict[str, float]]:
    """Mean episode rows of ``uavopt solve`` / ``evaluate`` outputs (``<scenario>_
    <method>[_<key>].csv`` in ``folder``, the method from the rows' ``method`` or
    ``policy`` column) on exactly ``seeds``; methods that lack a seed are left out."""
    out: dict[str, dict[str, float]] = {}
    if folder is None:
        return out
    for path in sorted(Path(folder).glob(f"{SCENARIO}_*.csv")):
        with open(path) as f:
            text = [r for r in csv.DictReader(f) if int(r["seed"]) in seeds]
        rows = [{c: float(r[c]) if r[c] else float("nan") for c in TEST_COLS} for r in text]
        if sorted(int(r["seed"]) for r in text) == sorted(seeds):
            first = text[0]
            name = first.get("method") or first.get("policy") or path.stem
            if first.get("completion"):  # solve_slot's completion of the method's flight
                name = f"{name}, {first['completion']} completion"
            out[name] = {c: float(np.mean([r[c] for r in rows])) for c in TEST_COLS}
    return out


def tested_runs(done: list[Path], algo: str) -> dict[str, list[list[dict[str, float]]]]:
    """The test rows of an algorithm's finished runs ``done``: ``{algo: [rows of
    each tested run]}``, and ``"<algo>, exact completion"`` beside it where every
    tested run also has a ``test_exact.csv`` (a row from some seeds only would not
    compare with the others); ``{}`` when none is tested."""
    tested = [r for r in done if (r / "test.csv").exists()]
    if not tested:
        return {}
    out = {algo: [read_numbers(r / "test.csv") for r in tested]}
    exact = [r / TEST_CSV["exact"] for r in tested]
    if all(e.exists() for e in exact):
        out[f"{algo}, exact completion"] = [read_numbers(e) for e in exact]
    return out


def table(args: argparse.Namespace) -> None:
    from scipy import stats

    out = Path(args.out)
    curves: dict[str, list[list[dict[str, float]]]] = {}
    tests: dict[str, list[list[dict[str, float]]]] = {}
    for algo in ALGORITHMS:
        done = finished_runs(out, algo, args.preset, SCENARIO)
        rows = [read_numbers(r / "eval.csv") for r in done]
        if args.at is not None:  # the same runs cut at a common budget
            rows = [[e for e in r if e["env_steps"] <= args.at] for r in rows]
            rows = [r for r in rows if r and r[-1]["env_steps"] == args.at]
        if rows:
            curves[algo] = rows
        if args.at is None:
            tests.update(tested_runs(done, algo))
    seeds = sorted({int(r["seed"]) for t in tests.values() for run in t for r in run})
    print(
        f"preset {args.preset}; last evaluation on the training evaluation seeds "
        "1000-1002; mean ± 95 % CI over training seeds"
    )
    heads = ["plateau at", "plateau wall [min]", "stable"]
    print("\n| algorithm | seeds | transitions | wall [min] | " + " | ".join(COLS + heads) + " |")
    print("|---" * (4 + len(COLS) + len(heads)) + "|")
    for algo, rows in curves.items():
        last = [r[-1] for r in rows]
        cells = [_cell(np.array([r[c] for r in last])) for c in COLS]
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
    if tests:
        print(
            f"\nselected policy (best.pt) on the unseen test seeds {seeds}: per training "
            "seed the mean over test seeds, then mean ± 95 % CI over training seeds; "
            "p: Welch's t-test of the return against han-matd3's"
        )
        print("\n| policy | seeds | " + " | ".join(TEST_COLS) + " | p vs han-matd3 |")
        print("|---" * (3 + len(TEST_COLS)) + "|")
        per = {
            algo: {c: np.array([np.mean([r[c] for r in run]) for run in t]) for c in TEST_COLS}
            for algo, t in tests.items()
        }
        ref = per.get("han-matd3")
        for algo, v in per.items():
            p = "-"
            if ref is not None and algo != "han-matd3" and len(v["return"]) > 1:
                p = f"{stats.ttest_ind(v['return'], ref['return'], equal_var=False).pvalue:.2g}"
            cells = [_cell(v[c]) for c in TEST_COLS]
            print(f"| {algo} | {len(v['return'])} | " + " | ".join(cells) + f" | {p} |")
        rows = [(f"{k} (a reference)", h) for k, h in references(args.references, seeds).items()]
        rows += [(f"{k} (heuristic)", h) for k, h in heuristics(seeds).items()]
        for name, h in rows:
            print(f"| {name} | - | " + " | ".join(f"{h[c]:.4g}" for c in TEST_COLS) + " | - |")
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7.5, 4.5))
        plot_curves(ax, curves)
        ax.set_title(f"calibrated-v1, preset {args.preset}", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.png, dpi=110)
        print(f"wrote {args.png}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--steps", type=int, default=100_000)
    r.add_argument("--eval-every", type=int, default=10_000)
    r.add_argument("--seeds", default="0-4")
    r.add_argument("--test-seeds", default="0-4", help="unseen episode seeds of test.csv")
    r.add_argument("--algos", default=",".join(ALGORITHMS))
    r.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET)
    r.add_argument("--out", default="runs/cmp")
    r.add_argument(
        "--done",
        help="a folder of committed outputs (e.g. benchmarks/results/learners): runs "
        "whose test.csv is there are skipped, so a fresh checkout resumes the rest, and "
        "each run tested now has its CSVs and curve copied there",
    )
    r.set_defaults(func=run)
    x = sub.add_parser("exact", help="run's slot hybrids completed exactly -> test_exact.csv")
    x.add_argument("--seeds", default="0-4")
    x.add_argument("--test-seeds", default="0-4", help="unseen episode seeds of test.csv")
    x.add_argument("--algos", default=",".join(ALGORITHMS))
    x.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET)
    x.add_argument("--out", default="runs/cmp")
    x.add_argument("--done", help="the committed outputs, as for run")
    x.set_defaults(func=exact)
    q = sub.add_parser("test", help="a finished run's best.pt on unseen seeds -> test.csv")
    q.add_argument("folder")
    q.add_argument("--test-seeds", default="0-4", help="unseen episode seeds of test.csv")
    q.add_argument(
        "--completion",
        choices=["exact"],
        help="a slot hybrid completed by MPC's exact slot solve -> test_exact.csv",
    )
    q.add_argument("--done", help="also copy the CSV into this folder's copy of the run")
    q.set_defaults(
        func=lambda a: print(
            test_policy(
                Path(a.folder),
                parse_seeds(a.test_seeds),
                a.completion,
                Path(a.done) if a.done else None,
            )
        )
    )
    t = sub.add_parser("table")
    t.add_argument("--out", default="runs/cmp")
    t.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET)
    t.add_argument("--png")
    t.add_argument(
        "--references",
        help="a folder of `uavopt solve` outputs (e.g. --method mpc) on the test seeds, "
        "shown beside the learners",
    )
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
