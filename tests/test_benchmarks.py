"""Every script in benchmarks/ runs, on a tiny budget, in a fresh process, and exits 0.

The budgets are each script's own flags set small (a fraction of a second per timing,
one seed, a few slots or transitions); the figures they print are not checked here,
only that the scripts that produce RESULTS.md's tables still run.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
GRID_CSV = "benchmarks/results/sweep_grid/calibrated-v1_sweep_cc76e2a8.csv"

#: script -> its arguments on a tiny budget
TINY: dict[str, list[str]] = {
    "env_throughput.py": ["--seconds", "0.05"],
    "model_throughput.py": ["--seconds", "0.05"],
    "model_ab.py": [".", ".", "--batches", "64", "--rounds", "1", "--seconds", "0.05"],
    "slot_solvers.py": [
        "--instances",
        "5",
        "--seeds",
        "1",
        "--sizes",
        "6",
        "--no-scip",
        "--large",
        "4,12",
        "--large-seeds",
        "1",
        "--limits",
        "0.2",
    ],
    "horizon_solvers.py": ["--seeds", "0", "--horizons", "3", "--compare-horizon", "3"],
    "startup.py": ["--repeats", "1"],
    "sweep_speedup.py": ["--param", "n_mt=6", "--seeds", "0", "--methods", "kmeans"],
    "grid_table.py": [GRID_CSV, "--policy", "han-matd3-randomized-v2", "--against", "kmeans"],
    "results_tables.py": ["--check"],
    "rl_throughput.py": [
        "--seconds",
        "1",
        "--algos",
        "matd3",
        "--known-cost",
        "--batches",
        "64",
        "--no-own-batch",
        "--num-envs",
        "64",
    ],
    "flight_jitter.py": ["--policy", "han-matd3-calibrated-v2", "--seeds", "0", "--horizon", "3"],
    "policy_anatomy.py": (
        "--policies kmeans-high,kmeans,han-matd3-calibrated-v2 --horizon 3 --seeds 0 "
        "--swap flight,offload --complete greedy"
    ).split(),
}
#: run by the pipeline test below (they need a trained run)
PIPELINE = {"rl_table.sh", "rl_curves.py", "ship_policy.py", "critic_resolution.py",
            "scale_table.py", "torchrl_mappo.py", "actor_gradients.py",
            "precision_resolution.py"}  # fmt: skip
HELPERS = {"__init__.py", "_timing.py", "_runs.py"}


def run(cmd: list[str], env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    done = subprocess.run(
        cmd,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **(env or {})},
    )
    assert done.returncode == 0, f"{' '.join(cmd)} exited {done.returncode}:\n" + (
        done.stdout[-1500:] + done.stderr[-3000:]
    )
    return done


def test_every_benchmark_script_has_a_tiny_run():
    scripts = {p.name for p in BENCH.iterdir() if p.suffix in (".py", ".sh")}
    assert scripts - HELPERS == set(TINY) | PIPELINE


@pytest.mark.parametrize("script", sorted(TINY))
def test_benchmark_runs_on_a_tiny_budget(script):
    run([sys.executable, str(BENCH / script), *TINY[script]])


def test_the_learners_pipeline_runs_on_a_tiny_budget(tmp_path):
    """benchmarks/rl_table.sh trains and tests a run (32 transitions, one test seed),
    ``rl_curves.py table`` tabulates it and ``ship_policy.py`` ships it (into a
    temporary folder, not rl/policies)."""
    runs, done, ship = tmp_path / "runs", tmp_path / "done", tmp_path / "ship"
    budget = {"STEPS": "32", "EVAL_EVERY": "32", "SEEDS": "0", "TEST_SEEDS": "0",
              "ALGOS": "matd3", "TAUGHT": "", "EXACT": ""}  # fmt: skip
    budget.update(RUNS=str(runs), DONE=str(done))
    run(["bash", str(BENCH / "rl_table.sh")], env=budget)
    name = "matd3_uavopt-v6_calibrated-v1_seed0"
    assert sorted(p.name for p in (done / name).iterdir()) == ["eval.csv", "test.csv"]
    table = run([sys.executable, str(BENCH / "rl_curves.py"), "table", "--out", str(done),
                 "--preset", "uavopt-v6"])  # fmt: skip
    assert "| matd3 | 1 |" in table.stdout
    ship.mkdir()
    run([sys.executable, str(BENCH / "ship_policy.py"), str(runs / name), "tiny", "--into",
         str(ship)])  # fmt: skip
    assert sorted(p.name for p in ship.iterdir()) == [
        "tiny.curve.csv",
        "tiny.curve.png",
        "tiny.json",
        "tiny.pt",
    ]


def test_the_critic_resolution_runs_on_a_tiny_scale_run(tmp_path):
    """benchmarks/critic_resolution.py reads a train-scale run (here with
    known_cost and the placement term) and scores a few perturbations against
    Monte-Carlo; benchmarks/actor_gradients.py splits its actor's gradient."""
    out = tmp_path / "runs"
    run([sys.executable, "-m", "uavopt.cli", "train-scale", "--steps", "48", "--num-envs", "8",
         "--warmup", "16", "--batch-size", "32", "--eval-every", "48", "--eval-seeds", "1000",
         "--eval-horizon", "2", "--horizon", "6", "--algo-set", "known_cost=true",
         "--algo-set", "shaping=1.0", "--algo-set", "preact_penalty=0.001", "--quiet",
         "--out", str(out)])  # fmt: skip
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    done = run([sys.executable, str(BENCH / "critic_resolution.py"), "--run", str(folder),
                "--states", "2", "--slots", "0,1", "--perturb", "1", "--lookahead", "3",
                "--out", str(tmp_path / "c.csv")])  # fmt: skip
    assert "known_cost=True" in done.stdout and "shares" in done.stdout
    assert (tmp_path / "c.csv").exists()
    # benchmarks/actor_gradients.py splits the actor's gradient of the same run
    parts = run([sys.executable, str(BENCH / "actor_gradients.py"), "--run", str(folder),
                 "--batch", "16", "--out", str(tmp_path / "g.csv")])  # fmt: skip
    for term in ("critic", "known cost", "placement F", "preact penalty"):
        assert term in parts.stdout, term
    # benchmarks/precision_resolution.py: its critic and actor in float32 and bfloat16
    prec = run([sys.executable, str(BENCH / "precision_resolution.py"), "--run", str(folder),
                "--batch", "16"])  # fmt: skip
    assert "16 replay samples" in prec.stdout and "ΔQ" in prec.stdout


def test_the_scale_table_trains_tests_and_tabulates_on_a_tiny_budget(tmp_path):
    """benchmarks/scale_table.py trains an off-policy and an on-policy learner, tests
    both policies of each on unseen seeds, skips what is done, and tabulates."""
    out, done = tmp_path / "runs", tmp_path / "done"
    flags = ("--num-envs 8 --warmup 16 --batch-size 16 --eval-every 32 --eval-seeds 1000 "
             "--eval-horizon 2 --horizon 4")  # fmt: skip
    args = [sys.executable, str(BENCH / "scale_table.py"), "run", "--algos", "matd3,mappo",
            "--seeds", "0", "--steps", "32", "--test-seeds", "0-1", "--test-horizon", "2",
            f"--train-flags={flags}", "--off-policy-set", "known_cost=true",
            "--out", str(out), "--done", str(done)]  # fmt: skip
    run(args)
    names = sorted(p.name for p in done.iterdir())
    assert len(names) == 3 and "kmeans-high_test.csv" in names
    assert any("known_cost=True" in n for n in names)  # off-policy only
    assert any(n.startswith("mappo_") and "known_cost" not in n for n in names)
    again = run(args)  # everything done: nothing trained
    assert "tested" not in again.stdout
    table = run([sys.executable, str(BENCH / "scale_table.py"), "table", "--done", str(done),
                 "--markdown"])  # fmt: skip
    assert "| kmeans-high |" in table.stdout and "selected" in table.stdout


def test_torchrls_mappo_trains_and_every_command_scores_it(tmp_path):
    """benchmarks/torchrl_mappo.py trains TorchRL's MAPPO on the PettingZoo
    environment (two collections), and ``uavopt simulate`` plays the result as
    ``benchmarks.torchrl_mappo:policy``; its weights key the cached results, so a
    retrained actor is played again, not served from the cache."""
    pytest.importorskip("torchrl")
    out = tmp_path / "mappo"
    train = [sys.executable, str(BENCH / "torchrl_mappo.py"), "--frames", "200",
             "--frames-per-batch", "100", "--envs", "2", "--minibatch", "50", "--epochs", "1",
             "--horizon", "5", "--hidden", "16", "--quiet", "--out", str(out)]  # fmt: skip
    run(train)
    assert {p.name for p in out.iterdir()} == {"actor.pt", "train.csv", "record.json"}
    record = json.loads((out / "record.json").read_text())
    assert record["heuristic_prior"] is False and record["frames"] == 200
    env = {"UAVOPT_TORCHRL_POLICY": str(out)}
    sim = [sys.executable, "-m", "uavopt.cli", "simulate", "--policy",
           "benchmarks.torchrl_mappo:policy", "--seeds", "0", "--horizon", "3", "--out",
           str(tmp_path / "s")]  # fmt: skip
    run(sim, env=env)
    run(sim, env=env)  # the same actor: the same key, its episode reused
    assert len(list((tmp_path / "s" / "episodes").iterdir())) == 1
    run([*train[:-1], str(out), "--seed", "1"], env=env)  # another actor, same file name
    run(sim, env=env)
    assert len(list((tmp_path / "s" / "episodes").iterdir())) == 2  # a key of its own
