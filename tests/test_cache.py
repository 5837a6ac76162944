"""The result cache (uavopt/cache.py): one key for every command, checked reads that
name, move aside and recompute a bad file, and statuses that decide what is stored."""

import json
import os
import shutil
import subprocess
import sys

import pytest

import uavopt
from uavopt import cache, io
from uavopt.cli import main

SC = uavopt.load_scenario("calibrated-v1")
POLICY = "han-matd3-uavopt-v3"


@pytest.fixture(autouse=True)
def _no_pending_interrupt():
    io.INTERRUPT_SEEN.clear()
    yield
    io.INTERRUPT_SEEN.clear()


# -- the key -------------------------------------------------------------------


def test_the_key_changes_with_the_policy_files_bytes(tmp_path):
    pytest.importorskip("torch")
    shipped = cache.policy_file(POLICY)
    mine = tmp_path / "p.pt"
    shutil.copyfile(shipped, mine)
    a = cache.result_key(SC, "learned", 10, policy=mine)
    assert a == cache.result_key(SC, "learned", 10, policy=POLICY)  # same bytes, same key
    blob = bytearray(mine.read_bytes())
    blob[-1] ^= 1  # one bit of the file
    mine.write_bytes(bytes(blob))
    assert cache.result_key(SC, "learned", 10, policy=mine) != a
    with pytest.raises(FileNotFoundError):
        cache.result_key(SC, "learned", 10, policy=tmp_path / "none.pt")


def test_the_key_changes_with_every_option_the_method_reads_and_only_those():
    from solvers.config import NSGA2Config, PlannerConfig
    from solvers.episodes import episode_key

    base = {"planner": PlannerConfig(), "nsga2": NSGA2Config()}
    other_planner = {**base, "planner": PlannerConfig(max_iter=151)}
    other_nsga = {**base, "nsga2": NSGA2Config(pop_size=8)}
    mpc = episode_key(SC, "mpc", 10, base)
    assert episode_key(SC, "mpc", 10, other_planner) != mpc
    assert episode_key(SC, "mpc", 10, other_nsga) == mpc  # NSGA-II's are not MPC's
    assert episode_key(SC, "mpc", 10, {}) == mpc  # a missing option is its default
    assert episode_key(SC, "nsga2", 10, other_nsga) != episode_key(SC, "nsga2", 10, base)
    assert episode_key(SC, "kmeans", 10, other_planner) == episode_key(SC, "kmeans", 10, base)
    # a tuple option as data: the order of the starts is part of the options
    starts = {"planner": PlannerConfig(mpc_starts=("heuristic", "shift"))}
    assert episode_key(SC, "mpc", 10, starts) != mpc


def test_the_key_changes_with_the_scenario_method_horizon_and_seed():
    key = cache.result_key(SC, "kmeans", 10, seed=0)
    others = [
        cache.result_key(SC.replace(bw_uav=SC.bw_uav * 1.0001), "kmeans", 10, seed=0),
        cache.result_key(SC.replace(n_mt=SC.n_mt + 1), "kmeans", 10, seed=0),
        cache.result_key(SC, "greedy", 10, seed=0),
        cache.result_key(SC, "kmeans", 11, seed=0),
        cache.result_key(SC, "kmeans", 10, seed=1),
        cache.result_key(SC, "kmeans", 10),
        cache.result_key(SC, "kmeans", 10, {"x": 1}, seed=0),
    ]
    assert len({key, *others}) == len(others) + 1
    assert cache.result_key(SC, "kmeans", 10, seed=0) == key


def test_the_key_is_the_same_in_another_process():
    from solvers.config import PlannerConfig
    from solvers.episodes import episode_key

    planner = {"planner": PlannerConfig(window=4, replan_every=2)}
    here = [cache.result_key(SC, "kmeans", 7, seed=3), episode_key(SC, "mpc", 7, planner)]
    probe = (
        "import uavopt; from uavopt.cache import result_key\n"
        "from solvers.config import PlannerConfig; from solvers.episodes import episode_key\n"
        "sc = uavopt.load_scenario('calibrated-v1')\n"
        "print(result_key(sc, 'kmeans', 7, seed=3))\n"
        "print(episode_key(sc, 'mpc', 7, {'planner': PlannerConfig(window=4, replan_every=2)}))\n"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}  # no str hash() in the key
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, env=env).stdout.split()  # fmt: skip
    assert out == here


def test_the_key_is_built_from_data_never_from_a_repr():
    from solvers.config import PlannerConfig

    data = cache.canonical({"planner": PlannerConfig(window=4, replan_every=2)})
    assert data["planner"]["type"] == "PlannerConfig" and data["planner"]["window"] == 4
    assert data["planner"]["mpc_starts"] == ["shift", "heuristic"]
    with pytest.raises(TypeError, match="as data"):
        cache.result_key(SC, "kmeans", 3, {"callback": object()})


def test_the_code_digest_follows_the_source_files(tmp_path, monkeypatch):
    pkg = tmp_path / "digest_probe_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cache, "CODE_PACKAGES", ("digest_probe_pkg",))
    digest = cache.code_digest.__wrapped__  # the once-per-process value, computed again
    a = digest()
    assert digest() == a
    (pkg / "__init__.py").write_text("X = 2\n")
    b = digest()
    (pkg / "sub.py").write_text("")
    assert len({a, b, digest()}) == 3
    assert cache.code_version()["uavopt"] and len(cache.code_version()["code"]) == 64


# -- corrupt files: named, moved aside, recomputed ----------------------------------

CORRUPT = {
    "empty": b"",
    "truncated": b'{"seed": 0, "scenario": "calibrated-v1", "ret',
    "not UTF-8": b"\xff\xfe\x00garbage",
    "a list": b"[1, 2, 3]",
    "wrong type": None,  # the stored row with "return" as a string
    "missing field": None,  # the stored row without "cost"
    "another seed": None,
    "unfinished status": None,
}


def _corrupt(path, case):
    row = json.loads(path.read_text())
    if CORRUPT[case] is not None:
        path.write_bytes(CORRUPT[case])
    elif case == "wrong type":
        path.write_text(json.dumps({**row, "return": "12.5"}))
    elif case == "missing field":
        path.write_text(json.dumps({k: v for k, v in row.items() if k != "cost"}))
    elif case == "another seed":
        path.write_text(json.dumps({**row, "seed": 7}))
    else:
        path.write_text(json.dumps({**row, "status": "interrupted"}))


def _simulate(out):
    main(["simulate", "--policy", "kmeans", "--seeds", "0-1", "--horizon", "3", "--quiet",
          "--out", str(out)])  # fmt: skip


@pytest.mark.parametrize("case", [*CORRUPT, "a folder"])
def test_a_corrupt_episode_file_is_named_moved_aside_and_recomputed(tmp_path, capsys, case):
    _simulate(tmp_path)
    (summary,) = tmp_path.glob("calibrated-v1_kmeans_*.csv")
    want_csv = summary.read_text()
    (cached,) = (tmp_path / "episodes").rglob("seed_0.json")
    want_row = json.loads(cached.read_text())
    if case == "a folder":
        cached.unlink()
        (cached / "inner").mkdir(parents=True)
    else:
        _corrupt(cached, case)
    capsys.readouterr()
    _simulate(tmp_path)
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert str(cached) in err[0] and "unreadable" in err[0]
    assert "moved to seed_0.json.corrupt" in err[0] and "recomputing" in err[0]
    assert cached.with_name("seed_0.json.corrupt").exists()
    assert json.loads(cached.read_text()) == want_row  # recomputed: the same episode
    assert summary.read_text() == want_csv
    _simulate(tmp_path)  # now it is read back silently
    assert capsys.readouterr().err.strip() == ""


def test_a_second_corrupt_copy_does_not_overwrite_the_first(tmp_path, capsys):
    _simulate(tmp_path)
    (cached,) = (tmp_path / "episodes").rglob("seed_1.json")
    for text in ("", "{"):
        cached.write_text(text)
        _simulate(tmp_path)
    assert cached.with_name("seed_1.json.corrupt").read_text() == ""
    assert cached.with_name("seed_1.json.corrupt.1").read_text() == "{"
    assert "seed_1.json.corrupt.1" in capsys.readouterr().err


def test_a_corrupt_sweep_job_is_named_moved_aside_and_recomputed(tmp_path, capsys):
    from solvers.sweep import SweepSpec, run_sweep, sweep_jobs

    spec = SweepSpec(SC, {"n_mt": (6, 8)}, ("kmeans",), (0, 1), 3)
    rows, _ = run_sweep(spec, tmp_path)
    jobs, _ = sweep_jobs(spec)
    bad = [tmp_path / j.file for j in jobs[:3]]
    bad[0].write_text("")
    bad[1].write_text('{"param": "n_mt", "value": 6, "method": "kmeans", "seed": 1, "re')
    text = json.loads(bad[2].read_text())
    bad[2].write_text(json.dumps({**text, "latency": None}))
    capsys.readouterr()
    ran = []
    again, _ = run_sweep(spec, tmp_path, progress=lambda job, row: ran.append(job.file))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all("unreadable" in e and "moved to" in e for e in err)
    for path, line in zip(bad, err, strict=True):
        assert str(path) in line and path.with_name(path.name + ".corrupt").exists()
    assert sorted(ran) == sorted(j.file for j in jobs[:3])  # those three ran again

    def no_time(rs):
        return [{k: v for k, v in r.items() if k != "time"} for r in rs]

    assert no_time(again) == no_time(rows)


def test_a_corrupt_per_slot_file_of_gap_reruns_its_episode(tmp_path, capsys):
    args = ["gap", "--policy", "kmeans", "--seeds", "0", "--horizon", "2", "--node-limit", "3",
            "--quiet", "--out", str(tmp_path)]  # fmt: skip
    main(args)
    (slots,) = (tmp_path / "episodes").rglob("seed_0_slots.json")
    want = slots.read_text()
    slots.write_text('[{"slot": 0')
    capsys.readouterr()
    main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(slots) in err[0] and "moved to" in err[0]
    assert slots.read_text() == want


def test_a_corrupt_bound_of_reproduce_is_recomputed(tmp_path, capsys):
    from rl.reproduce import _bounds
    from solvers.sweep import SweepSpec

    spec = SweepSpec(SC, {"n_mt": (6,)}, ("kmeans",), (0,), 2)
    first = _bounds(spec, tmp_path, None)
    (stored,) = (tmp_path / "bounds").rglob("*.json")
    stored.write_text('{"bound": "low", "seed": 0}')
    assert _bounds(spec, tmp_path, None) == first
    err = capsys.readouterr().err
    assert str(stored) in err and "'bound'" in err and "moved to" in err


# -- statuses: what is stored --------------------------------------------------


def _run_with(status, calls):
    def run(seed, progress):
        calls.append(seed)
        progress(1)
        return {"seed": seed, "cost": 1.0, "status": status}

    return run


@pytest.mark.parametrize("status", ["optimal", "feasible", "limit"])
def test_finished_and_limit_rows_are_stored_with_their_label(tmp_path, status):
    calls = []
    rows = cache.cached_episodes(tmp_path, [0, 1], 1, _run_with(status, calls), "t", quiet=True,
                                 numbers=("cost",))  # fmt: skip
    assert [r["status"] for r in rows] == [status] * 2
    assert json.loads((tmp_path / "seed_1.json").read_text())["status"] == status
    again = cache.cached_episodes(tmp_path, [0, 1], 1, _run_with(status, calls), "t",
                                  quiet=True, numbers=("cost",))  # fmt: skip
    assert again == rows and calls == [0, 1]  # reused, not run again


def test_a_failed_row_is_reported_but_never_stored(tmp_path, capsys):
    calls = []
    rows = cache.cached_episodes(tmp_path, [0], 1, _run_with("failed", calls), "mpc", quiet=True)
    assert rows[0]["status"] == "failed" and not (tmp_path / "seed_0.json").exists()
    assert "mpc seed 0 ended 'failed'" in capsys.readouterr().err
    cache.cached_episodes(tmp_path, [0], 1, _run_with("failed", calls), "mpc", quiet=True)
    assert calls == [0, 0]  # tried again


def test_an_interrupted_row_stops_the_command_and_is_never_stored(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        cache.cached_episodes(tmp_path, [0], 1, _run_with("interrupted", []), "t", quiet=True)
    assert list(tmp_path.iterdir()) == []


def test_a_ctrl_c_that_a_solver_swallowed_still_stops_before_the_store(tmp_path):
    """CasADi catches a SIGINT inside IPOPT and returns: the handler of the uavopt
    command has remembered it (uavopt.io.INTERRUPT_SEEN), so the next slot or the
    store raises, and the episode computed meanwhile is not stored."""
    done = []

    def swallowed(seed, progress):
        if seed == 1:
            io.INTERRUPT_SEEN.set()  # what uavopt.io.on_sigint does, then "caught"
        done.append(seed)
        return {"seed": seed, "cost": 1.0, "status": "feasible"}

    with pytest.raises(KeyboardInterrupt):
        cache.cached_episodes(tmp_path, [0, 1, 2], 1, swallowed, "t", quiet=True)
    assert done == [0, 1] and sorted(p.name for p in tmp_path.iterdir()) == ["seed_0.json"]
    io.INTERRUPT_SEEN.set()
    with pytest.raises(KeyboardInterrupt):
        cache.store_record(tmp_path / "x.json", {})
    assert not (tmp_path / "x.json").exists()


def test_an_mpc_episode_at_the_iteration_cap_is_stored_labelled_limit(tmp_path):
    import csv

    args = ["solve", "--method", "mpc", "--seeds", "0", "--horizon", "2", "--window", "2",
            "--replan-every", "1", "--max-iter", "1", "--quiet", "--out",
            str(tmp_path)]  # fmt: skip
    main(args)
    (rows_csv,) = tmp_path.glob("calibrated-v1_mpc_*.csv")
    (row,) = csv.DictReader(open(rows_csv))
    assert row["status"] == "limit" and "Maximum_Iterations_Exceeded" in row["ipopt_status"]
    (stored,) = (tmp_path / "episodes").rglob("seed_0.json")
    assert json.loads(stored.read_text())["status"] == "limit"
    before = stored.stat().st_mtime_ns
    main(args)  # reused with its label, not run again
    assert stored.stat().st_mtime_ns == before


def test_the_cache_statuses_are_solver_statuses():
    from solvers.result import Status

    assert {*cache.CACHED, cache.FAILED, cache.INTERRUPTED} <= {s.value for s in Status}
    assert cache.combined_status("optimal", "limit", "feasible") == "limit"
    assert cache.combined_status("feasible", "failed", "limit") == "failed"
    assert cache.combined_status("infeasible", "optimal") in ("infeasible", "optimal")


def test_compare_rows_carry_a_status(tmp_path):
    import csv

    main(["compare", "--methods", "kmeans,greedy", "--seeds", "0", "--horizon", "2", "--quiet",
          "--out", str(tmp_path)])  # fmt: skip
    (rows_csv,) = [p for p in tmp_path.glob("*_compare_*.csv") if "summary" not in p.name]
    assert {r["status"] for r in csv.DictReader(open(rows_csv))} == {"feasible"}
    summary = rows_csv.with_name(rows_csv.stem + "_summary.csv")
    assert [r["status"] for r in csv.DictReader(open(summary))] == ["feasible"] * 2
