"""Tiny end-to-end runs of the ``uavopt`` command."""

import csv
import subprocess
import sys

import pytest

import uavopt
from uavopt.cli import main
from uavopt.io import parse_seeds


def summary(folder, tag):
    """The one summary file ``<tag>_<run key>.csv`` (or a suffix's) in ``folder``."""
    found = sorted(p for p in folder.glob(f"{tag}_*.csv") if len(p.stem) == len(tag) + 9)
    assert len(found) == 1, found
    return found[0]


def test_simulate_writes_table_csv_and_plot(tmp_path, capsys):
    main(["simulate", "--policy", "greedy", "--seeds", "0-1", "--horizon", "5",
          "--out", str(tmp_path), "--plot"])  # fmt: skip
    out = capsys.readouterr().out
    assert "latency" in out and "return" in out
    csv_path = summary(tmp_path, "calibrated-v1_greedy")
    rows = list(csv.DictReader(open(csv_path)))
    assert [r["seed"] for r in rows] == ["0", "1"]
    for col in ["latency", "energy", "similarity", "sem_ok", "return", "v_semantic"]:
        assert col in rows[0]
    assert (tmp_path / f"{csv_path.stem}_seed0_paths.png").stat().st_size > 1000
    assert f"wrote {tmp_path / csv_path.stem}_seed0_paths.png" in out
    # the scenario written beside the results loads back to the one that ran
    sc = uavopt.load_scenario(tmp_path / f"{csv_path.stem}_scenario.toml")
    assert sc == uavopt.load_scenario("calibrated-v1")


def test_simulate_is_reproducible_and_resumes(tmp_path):
    args = ["simulate", "--policy", "kmeans", "--seeds", "3", "--horizon", "4", "--quiet"]
    main([*args, "--out", str(tmp_path / "a")])
    main([*args, "--out", str(tmp_path / "b")])
    a = summary(tmp_path / "a", "calibrated-v1_kmeans").read_text()
    assert a == summary(tmp_path / "b", "calibrated-v1_kmeans").read_text()
    # a finished episode is reused: tamper with its cache and see it come back
    cache = next((tmp_path / "a" / "episodes").rglob("seed_3.json"))
    cache.write_text(cache.read_text().replace('"seed": 3', '"seed": 3, "marker": 1'))
    main([*args, "--out", str(tmp_path / "a")])
    assert "marker" in summary(tmp_path / "a", "calibrated-v1_kmeans").read_text()


def test_episode_matches_library_rollout(tmp_path):
    from uavopt.rollout import run_episode

    main(["simulate", "--seeds", "2", "--horizon", "3", "--quiet", "--out", str(tmp_path)])
    row = next(csv.DictReader(open(summary(tmp_path, "calibrated-v1_greedy"))))
    sc = uavopt.load_scenario()
    ep = run_episode(sc, uavopt.policies.greedy, seed=2, horizon=3)
    assert float(row["return"]) == pytest.approx(ep.summary["return"], rel=1e-12)


@pytest.mark.parametrize(
    "argv,match",
    [
        (["simulate", "--seeds", "4-1"], "bad seed list '4-1'"),
        (["simulate", "--policy", "best"], "--policy: no policy 'best'"),
        (["simulate", "--set", "n_mt=0"], "'n_mt' must be an integer in"),
        (["simulate", "--scenario", "paper-v9"], "unknown scenario 'paper-v9'"),
        (["simulate", "--horizon", "0"], "--horizon must be >= 1"),
    ],
)
def test_bad_flags_get_one_line_errors(argv, match):
    proc = subprocess.run(
        [sys.executable, "-m", "uavopt.cli", *argv], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert match in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_scenario_show_and_dump(tmp_path, capsys):
    main(["scenario", "show", "paper-v1"])
    assert "interference" in capsys.readouterr().out
    main(["scenario", "dump", "paper-v1", "--set", "n_mt=14"])
    path = tmp_path / "my.toml"
    path.write_text(capsys.readouterr().out)
    assert uavopt.load_scenario(path) == uavopt.load_scenario("paper-v1", n_mt=14)


def test_different_runs_never_write_the_same_summary(tmp_path):
    """Once, --set n_mt=6 --horizon 20 replaced the n_mt=14 run's CSV, a
    shorter --horizon the 200-slot one, an edited TOML the preset's. Every run's
    summary files carry its identity; the same run rewrites its own."""
    base = ["simulate", "--policy", "kmeans", "--quiet", "--out", str(tmp_path)]
    runs = [
        ["--seeds", "0", "--horizon", "3"],
        ["--seeds", "0", "--horizon", "4"],
        ["--seeds", "0-1", "--horizon", "3"],
        ["--seeds", "0", "--horizon", "3", "--set", "n_mt=6"],
        ["--seeds", "0", "--horizon", "3", "--set", "n_mt=7"],
    ]
    toml = tmp_path / "edited.toml"
    toml.write_text(uavopt.dump_scenario(uavopt.load_scenario()).replace("n_mt = 10", "n_mt = 5"))
    runs.append(["--seeds", "0", "--horizon", "3", "--scenario", str(toml)])
    for extra in runs:
        main([*base, *extra])
    csvs = sorted(tmp_path.glob("*.csv"))
    assert len(csvs) == len(runs)
    assert sum("calibrated-v1+custom" in p.name for p in csvs) == 3  # the edited file too
    main([*base, *runs[0]])  # the same run again: its own file, no new one
    assert sorted(tmp_path.glob("*.csv")) == csvs


def test_parse_seeds():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,2,5") == [0, 2, 5]
    assert parse_seeds("0-1,7") == [0, 1, 7]
    for bad in ["", "a", "3-1", "-2", "1,1"]:
        with pytest.raises(ValueError):
            parse_seeds(bad)
    assert len(parse_seeds("0-9999")) == 10_000
    for huge in ["0-99999999", "0-5000,6000-11000"]:  # capped, not built
        with pytest.raises(ValueError, match="at most 10000 seeds"):
            parse_seeds(huge)


@pytest.mark.parametrize("doc", ["README.md", "docs/env.md"])
def test_python_examples_in_docs_run(doc):
    """Every python example of the docs runs as written."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / doc).read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```python\n")[1:]]
    assert blocks
    for block in blocks:
        exec(compile(block, doc, "exec"), {})


def test_solve_slot_prints_table_and_writes_json(tmp_path, capsys):
    import json

    path = tmp_path / "slot.json"
    main(["solve-slot", "--set", "n_mt=5", "--seed", "0", "--slot", "20", "--json", str(path)])
    out = capsys.readouterr().out
    assert "offload" in out and "bound" in out and "gap" in out
    res = json.loads(path.read_text())
    assert res["status"] in ("optimal", "infeasible") and len(res["decision"]["offload"]) == 5
    if res["status"] == "optimal":
        assert res["bound"] <= res["cost"] + 1e-12 and res["gap"] <= 1e-6


def test_solve_slot_bad_flags():
    proc = subprocess.run(
        [sys.executable, "-m", "uavopt.cli", "solve-slot", "--method", "fast"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "invalid choice: 'fast'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_closed_pipe_and_ctrl_c_end_without_a_traceback(monkeypatch, capsys):
    import subprocess
    import sys

    out = subprocess.run(
        f"{sys.executable} -m uavopt.cli scenario show | head -1",
        shell=True, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert "Traceback" not in out.stderr and "parameter" in out.stdout
    from uavopt import cli

    def interrupted(args):
        raise KeyboardInterrupt

    parser = cli.build_parser()
    args = parser.parse_args(["scenario", "show"])
    monkeypatch.setattr(args, "func", interrupted)
    monkeypatch.setattr(
        cli, "build_parser", lambda: type("P", (), {"parse_args": lambda s, a: args})()
    )
    with pytest.raises(SystemExit) as exc:
        cli.main(["scenario", "show"])
    assert exc.value.code == 130
    assert "interrupted" in capsys.readouterr().err


HELP_COMMANDS = [[], ["simulate"], ["solve"], ["solve-slot"], ["gap"], ["compare"], ["train"],
                 ["evaluate"], ["scenario"]]  # fmt: skip


@pytest.mark.parametrize("cmd", HELP_COMMANDS)
def test_help_imports_no_heavy_library(cmd):
    """``--help`` of the command and of every subcommand loads none of
    torch, cvxpy, casadi, pymoo (they made start-up take 4-12 s); the time itself is
    measured by ``benchmarks/startup.py``, not here."""
    probe = (
        "import sys, runpy\n"
        "sys.argv = ['uavopt'] + sys.argv[1:] + ['--help']\n"
        "try:\n    runpy.run_module('uavopt.cli', run_name='__main__')\n"
        "except SystemExit:\n    pass\n"
        "print('HEAVY', sorted(m for m in ('torch', 'cvxpy', 'casadi', 'pymoo') "
        "if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe, *cmd], capture_output=True, text=True,
                         check=True).stdout  # fmt: skip
    assert "usage:" in out
    assert out.rstrip().endswith("HEAVY []"), out[-200:]


def test_ctrl_c_during_simulate_names_what_is_kept_and_the_rerun_resumes(
    tmp_path, monkeypatch, capsys
):
    """The interruption says how many episodes are kept and where; the
    same command then runs only the rest."""
    from uavopt import io, rollout

    monkeypatch.setattr(io, "SAVED", {})
    monkeypatch.setattr("uavopt.cli.SAVED", io.SAVED)
    real, calls = rollout.run_episode, []

    def third_is_interrupted(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(rollout, "run_episode", third_is_interrupted)
    args = ["simulate", "--policy", "kmeans", "--seeds", "0-3", "--horizon", "3", "--quiet",
            "--out", str(tmp_path)]  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        main(args)
    err = capsys.readouterr().err
    assert exc.value.code == 130 and "Traceback" not in err
    assert "kept 2 of 4 episodes in" in err and "rerun the same command" in err
    monkeypatch.setattr(rollout, "run_episode", real)
    calls.clear()
    counted = []
    monkeypatch.setattr(rollout, "run_episode", lambda *a, **k: counted.append(1) or real(*a, **k))
    main(args)
    assert len(counted) == 2  # the two finished episodes were not run again


def test_command_line_defaults_are_the_config_fields():
    from rl.config import TrainConfig
    from solvers.config import NSGA2Config, PlannerConfig
    from uavopt import cli
    from uavopt.io import parse_seeds

    parser = cli.build_parser()
    t = parser.parse_args(["train"])
    tc = TrainConfig()
    assert (t.steps, t.eval_every, t.checkpoint_every, t.threads) == (
        tc.steps, tc.eval_every, tc.checkpoint_every, tc.threads
    )  # fmt: skip
    assert tuple(parse_seeds(t.eval_seeds)) == tc.eval_seeds
    s = parser.parse_args(["solve"])
    nsga, plan = NSGA2Config(), PlannerConfig()
    assert (s.pop_size, s.generations) == (nsga.pop_size, nsga.n_gen)
    assert (s.window, s.replan_every, s.max_iter) == (plan.window, plan.replan_every, plan.max_iter)


@pytest.mark.parametrize("seeds", ["0-4", "1000-1002", "0,2,5", "0-2,9", "7", "3,1"])
def test_format_seeds_inverts_parse_seeds(seeds):
    from uavopt.io import format_seeds, parse_seeds

    assert parse_seeds(format_seeds(parse_seeds(seeds))) == parse_seeds(seeds)
    assert format_seeds(parse_seeds(seeds)) == seeds
