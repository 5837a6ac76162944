"""Sweeps (solvers/sweep.py, ``uavopt sweep``): rows, resumption, identity, backends."""

import json

import numpy as np
import pytest

import uavopt
from solvers.episodes import episode_summary
from solvers.sweep import SweepSpec, run_sweep, summarize_sweep, sweep_jobs
from uavopt.cli import main

SC = uavopt.load_scenario("calibrated-v1")


def _spec(**kw):
    base = dict(base=SC, params={"n_mt": (6, 8)}, methods=("greedy", "kmeans"), seeds=(0, 1),
                horizon=5)  # fmt: skip
    return SweepSpec(**{**base, **kw})


def test_sweep_rows_are_the_episodes_and_the_summary_their_mean(tmp_path):
    rows, notes = run_sweep(_spec(), tmp_path, workers=2)
    assert notes == [] and len(rows) == 2 * 2 * 2
    for r in rows:
        sc = SC.replace(n_mt=r["value"])
        want = episode_summary(sc, r["method"], r["seed"], 5, {})
        assert r["return"] == want["return"] and r["latency"] == want["latency"]
    summary = summarize_sweep(rows)
    assert len(summary) == 4 and all(e["seeds"] == 2 for e in summary)
    e = next(e for e in summary if e["value"] == 8 and e["method"] == "kmeans")
    mine = [r["return"] for r in rows if r["value"] == 8 and r["method"] == "kmeans"]
    assert e["return"] == pytest.approx(np.mean(mine)) and e["return_ci95"] > 0


def test_a_sweep_resumes_and_different_sweeps_never_share_a_file(tmp_path):
    spec = _spec()
    rows, _ = run_sweep(spec, tmp_path)
    jobs, _ = sweep_jobs(spec)
    files = [tmp_path / j.file for j in jobs]
    assert all(f.exists() for f in files)
    stamps = {f: f.stat().st_mtime_ns for f in files}
    files[3].unlink()  # as if killed before this job ended
    ran = []
    again, _ = run_sweep(spec, tmp_path, progress=lambda job, row: ran.append(job))
    assert [j.file for j in ran] == [jobs[3].file]
    assert all(f.stat().st_mtime_ns == stamps[f] for f in files if f != files[3])

    def no_time(rs):
        return [{k: v for k, v in r.items() if k != "time"} for r in rs]

    assert no_time(again) == no_time(rows)  # nothing finished is lost or changed
    assert json.loads(files[3].read_text())["return"] == rows[3]["return"]
    # anything that changes a row changes its file: the horizon, the scenario
    for other in (_spec(horizon=6), _spec(base=SC.replace(bw_uav=2 * SC.bw_uav))):
        theirs = {j.file for j in sweep_jobs(other)[0]}
        assert not theirs & {j.file for j in jobs}


def test_a_solvers_options_name_its_own_jobs_only():
    from solvers.config import NSGA2Config, PlannerConfig

    def files(options):
        spec = _spec(methods=("greedy", "mpc", "nsga2"), options=options)
        jobs = sweep_jobs(spec)[0]
        return {m: {j.file for j in jobs if j.method == m} for m in ("greedy", "mpc", "nsga2")}

    a = files({"planner": PlannerConfig(), "nsga2": NSGA2Config()})
    b = files({"planner": PlannerConfig(mpc_starts=("shift",)), "nsga2": NSGA2Config()})
    c = files({"planner": PlannerConfig(), "nsga2": NSGA2Config(pop_size=8)})
    assert a["greedy"] == b["greedy"] == c["greedy"]  # no solver options read
    assert a["mpc"] != b["mpc"] and a["mpc"] == c["mpc"]
    assert a["nsga2"] == b["nsga2"] and a["nsga2"] != c["nsga2"]


def test_learned_policies_are_skipped_where_their_m_differs(tmp_path):
    from rl.policy import shipped_policies

    name = shipped_policies()[0]
    spec = _spec(params={"n_mt": (6, 10)}, methods=("kmeans", name), seeds=(0,), horizon=3)
    rows, notes = run_sweep(spec, tmp_path)
    assert notes == [f"{name} skipped at n_mt=6: the policy was trained for N=3, M=10; "
                     "the scenario has N=3, M=6"]  # fmt: skip
    assert sorted((r["value"], r["method"]) for r in rows) == sorted(
        [(6, "kmeans"), (10, "kmeans"), (10, name)]
    )


def _tiny_policy(tmp_path, name, sc, seed, **train_kw):
    """A tiny trained policy file (rl's tiny test run) for ``sc``."""
    import dataclasses

    from rl.train import train
    from tests.rl_common import TC, tiny

    tc = dataclasses.replace(TC, **train_kw)
    out = tmp_path / name
    return train(tiny("han-matd3"), sc, seed, tc, out, progress=False, resume=False).policy


def test_a_template_loads_each_points_own_policy_and_a_padded_one_serves_every_m(tmp_path):
    from rl.policy import evaluate_policy, load_policy

    for m, seed in ((6, 1), (8, 2)):  # one policy trained per point, different seeds
        _tiny_policy(tmp_path, f"n_mt={m}", SC.replace(n_mt=m), seed)
    template = str(tmp_path / "n_mt={value}" / "policy.pt")
    padded = str(_tiny_policy(tmp_path, "rand", SC.replace(n_mt=6), 3,
                              randomize={"n_mt": (6, 9)}))  # fmt: skip
    spec = _spec(params={"n_mt": (6, 8, 10)}, methods=(template, padded), seeds=(0,), horizon=3)
    rows, notes = run_sweep(spec, tmp_path / "sweep")
    got = {(r["value"], r["method"]): r for r in rows}
    for m in (6, 8):  # each point's row is its own policy's episode
        own = load_policy(tmp_path / f"n_mt={m}" / "policy.pt")
        want = evaluate_policy(SC.replace(n_mt=m), own, [0], horizon=3)[0]["return"]
        assert got[m, template]["return"] == want
        assert got[m, template]["source"].endswith(f"n_mt={m}/policy.pt")
    assert got[6, template]["return"] != got[8, template]["return"]
    assert {v for v, meth in got if meth == padded} == {6, 8}  # M = 10 > its largest 9
    assert len(notes) == 2 and all("n_mt=10" in n for n in notes)  # no file; M too large
    # a retrained file is a new job (its weights are in the file name), not a reused row
    jobs = {j.file for j in sweep_jobs(spec)[0]}
    _tiny_policy(tmp_path, "n_mt=8", SC.replace(n_mt=8), 5, steps=64)
    assert {j.file for j in sweep_jobs(spec)[0]} - jobs  # the n_mt=8 job's file changed
    with pytest.raises(FileNotFoundError, match="no policy file at any point"):
        sweep_jobs(_spec(methods=(str(tmp_path / "nowhere={value}.pt"),)))


def test_the_ray_backend_gives_the_local_rows(tmp_path):
    pytest.importorskip("ray")
    spec = _spec(params={"n_mt": (6,)}, seeds=(0, 1), horizon=4)
    local, _ = run_sweep(spec, tmp_path / "local")
    remote, _ = run_sweep(spec, tmp_path / "ray", backend="ray", workers=2)
    strip = [{k: v for k, v in r.items() if k != "time"} for r in local]
    assert [{k: v for k, v in r.items() if k != "time"} for r in remote] == strip


def test_cli_sweep_writes_tables_and_a_figure_per_parameter(tmp_path, capsys):
    main(["sweep", "--param", "n_mt=6,8", "--param", "delta_th=0.7,0.8", "--seeds", "0",
          "--horizon", "3", "--methods", "kmeans", "--workers", "1",
          "--out", str(tmp_path)])  # fmt: skip
    out = capsys.readouterr().out
    assert "4 episodes run now, 0 reused" in out
    assert len(list(tmp_path.glob("*_n_mt.png"))) == 1
    assert len(list(tmp_path.glob("*_delta_th.png"))) == 1
    assert len(list(tmp_path.glob("*_summary.csv"))) == 1


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--param", "n_mtt=6,8"], ["n_mtt", "unknown"]),
        (["--param", "n_mt=0,8"], ["n_mt"]),
        (["--param", "n_mt"], ["--param takes NAME=V1,V2"]),
        (["--param", "n_mt=6", "--methods", "kmeanz"], ["--methods", "kmeanz"]),
        (["--param", "n_mt=6", "--workers", "0"], ["--workers"]),
        ([], ["--param"]),
    ],
)
def test_cli_sweep_bad_input_is_a_one_line_error(argv, words, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", *argv, "--out", str(tmp_path)])
    assert exc.value.code != 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    for w in words:
        assert w in err


# -- uavopt reproduce (rl/reproduce.py) -------------------------------------


def test_reproduce_writes_every_figure_resumes_and_the_bound_lies_below(tmp_path):
    """A tiny profile: every file is written, the certified horizon bound lies below
    every method's Σ C(t) at every point, and a second call runs no episode again."""
    from pathlib import Path

    from rl.reproduce import POLICY, Profile, reproduce

    profile = Profile(horizon=3, seeds=(0,), methods=("all-local", "kmeans", POLICY),
                      sweeps={"n_mt": (6, 10), "f_uav": (5e9,)})  # fmt: skip
    outputs = Path(__file__).resolve().parents[1] / "benchmarks/results/learners"
    said: list[str] = []
    files = reproduce(profile, tmp_path, outputs, workers=1, progress=said.append)
    names = {p.name for p in files}
    assert {"n_mt.png", "f_uav.png", "convergence.png", "attention.png", "reproduce.csv",
            "reproduce.md"} <= names  # fmt: skip
    assert all(p.stat().st_size > 0 for p in files)
    episodes = [s for s in said if " seed " in s and "return " in s]
    # the policy only at M = 10; f_uav = 5e9 is n_mt = 10's scenario: run once, both rows
    assert len(episodes) == 2 + 3
    assert any("skipped at n_mt=6" in s for s in said)
    with open(tmp_path / "reproduce.csv") as f:
        import csv

        rows = list(csv.DictReader(f))
    assert {r["method"] for r in rows if r["param"] == "f_uav"} == set(profile.methods)
    for r in rows:
        assert float(r["horizon_bound"]) <= float(r["cost"]) + 1e-9, r
        # one seed: the gap is that episode's, against that seed's bound, in %
        hb, cost = float(r["horizon_bound"]), float(r["cost"])
        assert float(r["gap"]) == pytest.approx(100 * (cost - hb) / abs(cost), rel=1e-9), r
    bounds = [s for s in said if "horizon lower bound (cost)" in s]
    assert len(bounds) == 2  # n_mt 6 and 10; f_uav = 5e9's is n_mt = 10's
    # the convergence figure's references: whole episodes on the evaluation seeds, the
    # certified upper bound on the return above each (one bound per evaluation seed)
    assert len([s for s in said if "horizon lower bound (return)" in s]) == 3
    md = (tmp_path / "reproduce.md").read_text()
    refs = md.split("References on the evaluation seeds [1000, 1001, 1002] (mean return): ")[1]
    refs, upper = refs.split("; certified upper bound on the return ")
    values = {m: float(v) for m, v in (x.rsplit(" ", 1) for x in refs.split(", "))}
    assert set(values) == set(profile.curve_references)
    assert all(v < float(upper.split(".\n")[0].rstrip(".")) for v in values.values())
    base = {(r["param"], r["horizon_bound"]) for r in rows if r["value"] in ("10", "5000000000.0")}
    assert len({b for _, b in base}) == 1 and len(base) == 2
    again: list[str] = []
    reproduce(profile, tmp_path, outputs, workers=1, progress=again.append)
    assert not [s for s in again if "return " in s or "horizon lower bound" in s]


def test_cli_reproduce_needs_one_profile(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--out", str(tmp_path)])
    assert exc.value.code != 0
    err = capsys.readouterr().err
    assert "--quick" in err and "Traceback" not in err


def test_solvers_reach_learned_policies_through_uavopt_alone():
    """The evaluation layer never imports rl: learned policies come through the
    entry point uavopt.policies.POLICY_SOURCES, which rl registers."""
    import ast
    from pathlib import Path

    import uavopt
    from rl.policy import shipped_policies

    for path in Path(__file__).resolve().parents[1].joinpath("solvers").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            assert not any(n == "rl" or n.startswith("rl.") for n in names), path.name
    assert uavopt.policies.learned_policy_names() == shipped_policies()
    pol = uavopt.policies.load_learned_policy("han-matd3-calibrated-v1")
    pol.check(SC)
    with pytest.raises(FileNotFoundError, match="no policy"):
        uavopt.policies.load_learned_policy("no-such-policy")


def test_local_workers_start_with_one_blas_thread_unless_the_user_set_it(monkeypatch):
    """Workers spawned under worker_threads see the thread variables; a value the user
    set is kept, and the parent's environment is restored afterwards."""
    import multiprocessing as mp
    import os
    from concurrent.futures import ProcessPoolExecutor

    from solvers.sweep import THREAD_VARS, worker_threads

    for k in THREAD_VARS:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    with worker_threads(1), ProcessPoolExecutor(1, mp.get_context("spawn")) as pool:
        seen = [pool.submit(os.getenv, k).result() for k in THREAD_VARS]
    assert seen == ["1", "1", "3"]
    assert "OMP_NUM_THREADS" not in os.environ and os.environ["MKL_NUM_THREADS"] == "3"
    with worker_threads(None):
        assert "OMP_NUM_THREADS" not in os.environ
    with pytest.raises(ValueError, match="threads_per_worker"), worker_threads(0):
        pass


def test_a_point_shared_by_two_parameters_runs_once_and_is_written_under_both(
    tmp_path, monkeypatch
):
    import solvers.sweep as sweep

    calls = []
    real = sweep._run_job

    def counted(*a):
        calls.append(a[:3])
        return real(*a)

    monkeypatch.setattr(sweep, "_run_job", counted)
    # n_mt = 10 and bw_uav = 2e7 are both calibrated-v1 itself
    spec = _spec(params={"n_mt": (8, SC.n_mt), "bw_uav": (SC.bw_uav,)}, methods=("kmeans",))
    rows, _ = run_sweep(spec, tmp_path)
    assert len(rows) == 3 * 2 and len(calls) == 2 * 2  # the shared point ran once a seed
    base = [r for r in rows if r["value"] in (SC.n_mt, SC.bw_uav)]
    assert {(r["param"], r["value"]) for r in base} == {("n_mt", SC.n_mt), ("bw_uav", SC.bw_uav)}
    for seed in (0, 1):
        a, b = (
            {k: v for k, v in r.items() if k not in ("param", "value")}
            for r in base
            if r["seed"] == seed
        )
        assert a == b
    # a file of one of them found on disk serves the other: delete bw_uav's, nothing runs
    jobs, _ = sweep_jobs(spec)
    for j in jobs:
        if j.param == "bw_uav":
            (tmp_path / j.file).unlink()
    calls.clear()
    again, _ = run_sweep(spec, tmp_path)
    assert calls == [] and again == rows


def test_one_summary_groups_rows_in_the_order_seen():
    from solvers.episodes import summarize_episodes
    from uavopt.rollout import ci95

    rows = [
        {"method": "b", "seed": 0, "cost": -1.0, "gap": 0.1, "status": "feasible"},
        {"method": "a", "seed": 0, "cost": -2.0, "gap": float("nan"), "status": "limit"},
        {"method": "b", "seed": 1, "cost": -3.0, "gap": 0.3, "status": "optimal"},
    ]
    out = summarize_episodes(rows, by=("method",), columns=("cost",), ranges=("gap",))
    assert [e["method"] for e in out] == ["b", "a"] and [e["seeds"] for e in out] == [2, 1]
    b = out[0]
    assert b["cost"] == -2.0 and b["cost_ci95"] == ci95(np.array([-1.0, -3.0]))
    assert (b["gap_min"], b["gap_max"]) == (0.1, 0.3) and b["status"] == "feasible;optimal"
    assert np.isnan(out[1]["gap"])  # an episode without a gap is not dropped
