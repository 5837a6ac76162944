"""The CasADi model equals the numpy model; the planners' completed episodes are
feasible and no worse than k-means hover; the CLI writes and resumes results."""

import dataclasses
import json

import casadi as ca
import numpy as np
import pytest

import uavopt
from solvers import casadi_model as cm
from solvers.planner import PlannerConfig, exogenous, mpc, plan, predict_mts
from uavopt.channel import channel_state
from uavopt.cli import main
from uavopt.rollout import run_episode

PRESETS = ["calibrated-v1", "paper-v1"]


def _dm(x):
    return ca.DM(np.asarray(x, float))


def _valid_decision(sc, state, rng):
    """A random decision meeting coverage and link constraints, with migrations."""
    n, m = sc.n_uav, sc.n_mt
    ch = channel_state(sc, state.uav_pos, state.mt_pos)
    off = np.where(rng.random(m) < 0.8, rng.integers(0, n, m), -1)
    off = np.where((off >= 0) & ch.cover[np.maximum(off, 0), np.arange(m)], off, -1)
    mig = np.where((off >= 0) & (rng.random(m) < 0.4), rng.integers(0, n, m), -1)
    mig = np.where(mig == off, -1, mig)
    mig = np.where((mig >= 0) & ch.links[np.maximum(off, 0), np.maximum(mig, 0)], mig, -1)
    return uavopt.Decision(
        offload=off,
        migrate=mig,
        bw=rng.uniform(1e5, 5e6, m),
        bw_mig=rng.uniform(1e5, 3e6, m),
        cpu=rng.uniform(1e8, 1e9, m),
        speed=rng.uniform(0, sc.v_max, n),
        heading=np.zeros(n),
        pitch=np.zeros(n),
    )


def _onehot(sc, dec):
    serve = np.zeros((sc.n_uav, sc.n_mt))
    execute = np.zeros((sc.n_uav, sc.n_mt))
    for i in range(sc.n_mt):
        if dec.offload[i] >= 0:
            serve[dec.offload[i], i] = 1.0
            execute[dec.migrate[i] if dec.migrate[i] >= 0 else dec.offload[i], i] = 1.0
    return serve, execute


@pytest.mark.parametrize("preset", PRESETS)
def test_casadi_channel_equals_numpy(preset):
    sc = uavopt.load_scenario(preset)
    rng = np.random.default_rng(3)
    for _ in range(10):
        s = uavopt.reset(sc, rng)
        mt = s.mt_pos.copy()
        mt[0, :2] = s.uav_pos[0, :2]  # an MT right below a UAV
        ch = channel_state(sc, s.uav_pos, mt)
        got = cm.a2g_channel(sc, _dm(s.uav_pos), _dm(mt))
        for key, want in [("d", ch.d_mt), ("plos", ch.plos), ("gain", ch.gain), ("sinr", ch.sinr)]:
            np.testing.assert_allclose(np.array(got[key]), want, rtol=1e-9, err_msg=key)
        np.testing.assert_array_equal(np.array(got["cover"]) > 0, ch.cover)
        a2a = cm.a2a_sinr(sc, _dm(s.uav_pos))
        np.testing.assert_allclose(np.array(a2a["sinr"]), ch.sinr_a2a, rtol=1e-9)
        np.testing.assert_array_equal(np.array(a2a["links"]) > 0, ch.links)
        delta = cm.similarity(sc, _dm(ch.sinr))
        np.testing.assert_allclose(np.array(delta), uavopt.abg_similarity(sc, ch.sinr), rtol=1e-12)


def test_casadi_propulsion_equals_numpy_and_smoothing_is_small():
    sc = uavopt.load_scenario("calibrated-v1")
    v = np.linspace(0, sc.v_max, 41)
    want = uavopt.cost.propulsion_power(sc, v)
    np.testing.assert_allclose(np.array(cm.propulsion_power(sc, _dm(v**2))).ravel(), want, 1e-12)
    smooth = np.array(cm.propulsion_power(sc, _dm(v**2), eps=1e-3)).ravel()
    assert np.max(np.abs(smooth - want)) < 1e-5  # W


@pytest.mark.parametrize("preset", PRESETS)
def test_casadi_slot_terms_equal_evaluate_slot(preset):
    sc = uavopt.load_scenario(preset)
    rng = np.random.default_rng(5)
    migrated = 0
    for _ in range(20):
        s = uavopt.reset(sc, rng)
        dec = _valid_decision(sc, s, rng)
        migrated += int((dec.migrate >= 0).sum())
        met = uavopt.evaluate_slot(sc, s, dec)
        serve, execute = _onehot(sc, dec)
        got = cm.slot_terms(
            sc,
            _dm(s.uav_pos),
            _dm(s.mt_pos),
            _dm(s.task_bits),
            _dm(serve),
            _dm(execute),
            _dm(dec.bw),
            _dm(dec.bw_mig),
            _dm(dec.cpu),
            _dm(dec.speed**2),
        )
        np.testing.assert_allclose(np.array(got["latency"]).ravel(), met.latency, rtol=1e-9)
        for key in ("latency_total", "energy_total", "similarity", "cost"):
            np.testing.assert_allclose(float(got[key]), getattr(met, key), rtol=1e-9, atol=1e-15)
    assert migrated > 0  # the migration terms were exercised


@pytest.mark.parametrize("preset", PRESETS)
def test_planner_cost_equals_evaluate_slot_at_its_shares(preset):
    """At integer offloading the planner's closed-form cost is C(t) of the decision
    with its proportional shares, as evaluate_slot computes it."""
    sc = uavopt.load_scenario(preset)
    rng = np.random.default_rng(7)
    for _ in range(10):
        s = uavopt.reset(sc, rng)
        dec = _valid_decision(sc, s, rng)
        dec = dec.replace(migrate=np.full(sc.n_mt, -1))
        serve, _ = _onehot(sc, dec)
        got = cm.planner_slot_cost(
            sc, _dm(s.uav_pos), _dm(s.mt_pos), _dm(s.task_bits), _dm(serve), _dm(dec.speed**2)
        )
        off = dec.offload >= 0
        bw = np.where(off, (np.array(got["bw_share"]) * serve).sum(0) * sc.bw_uav, 0.0)
        cpu = np.where(off, (np.array(got["cpu_share"]) * serve).sum(0) * sc.f_uav, 0.0)
        met = uavopt.evaluate_slot(sc, s, dec.replace(bw=bw, cpu=cpu))
        assert not any(int(v) for k, v in met.violations.items() if "budget" in k)
        np.testing.assert_allclose(float(got["cost"]), met.cost, rtol=1e-9)
        np.testing.assert_allclose(float(got["similarity"]), met.similarity, rtol=1e-9, atol=1e-15)


def test_exogenous_motion_does_not_depend_on_decisions():
    sc = uavopt.load_scenario("calibrated-v1")
    exo = exogenous(sc, seed=4, horizon=6)
    rng = np.random.default_rng(4)
    s = uavopt.reset(sc, rng)
    for t in range(6):
        np.testing.assert_array_equal(s.mt_pos, exo.mt_pos[t])
        np.testing.assert_array_equal(s.task_bits, exo.task_bits[t])
        s, _ = uavopt.step(sc, s, uavopt.policies.kmeans_hover(sc, s), rng)


def test_mpc_forecast_uses_the_present_only():
    sc = uavopt.load_scenario("calibrated-v1")
    s = uavopt.reset(sc, np.random.default_rng(0))
    pos, bits = predict_mts(sc, s, 4)
    np.testing.assert_array_equal(pos[0], s.mt_pos)
    np.testing.assert_array_equal(bits[0], s.task_bits)
    assert np.all(bits[1:] == 0.5 * (sc.task_bits_min + sc.task_bits_max))
    assert np.all((pos >= 0) & (pos <= sc.area_side))


def _no_violation_but_unreachable_semantics(res):
    """Every constraint holds, except δ(t) ≥ δ_th in slots where the slot solver
    proved it out of reach at the UAVs' positions (the UAVs start far from the MTs)."""
    assert res.summary["violations"] == res.summary["v_semantic"]
    for row in res.slots:
        assert row["violations"] == 0 or row["status"] == "infeasible"
        if row["status"] == "infeasible":  # proved out of reach, not a failed rounding
            assert row["shortfall"] > 0
            assert row["violations"] == 1 and row["similarity"] < 0.8


FAST = PlannerConfig(completion="greedy", max_iter=80)


@pytest.mark.parametrize("seed", [0, 1])
def test_planner_feasible_and_no_worse_than_kmeans(seed):
    sc = uavopt.load_scenario("calibrated-v1")
    horizon = 8
    res = plan(sc, seed, horizon, FAST)
    assert res.clairvoyant
    _no_violation_but_unreachable_semantics(res)
    km = run_episode(sc, uavopt.policies.kmeans_hover, seed, horizon).summary
    assert res.summary["cost"] <= km["cost"] + 1e-9
    # the relaxed plan is close to what its completion achieves
    assert abs(res.relaxed_cost - res.summary["cost"]) < 0.05 * abs(res.summary["cost"])
    assert res.uav_path.shape == (horizon + 1, sc.n_uav, 3)
    # the result protocol: an achieved episode, a reference with no bound
    from solvers import SolverResult

    assert isinstance(res, SolverResult) and res.status == "feasible" and res.bound == -np.inf
    assert res.cost == res.summary["cost"] and res.time == res.plan_time + res.complete_time


def test_planner_never_worse_than_its_heuristics_where_delta_th_is_out_of_reach():
    """δ_th out of reach (paper-v1, M = 14: δ_th out of reach in every slot): the
    completion takes the cheapest decision, not the most similar one, and the guard
    keeps the planner at least at every heuristic's return (it lost to k-means by
    34 % in Σ C before)."""
    sc = uavopt.load_scenario("paper-v1", n_mt=14)
    horizon = 6
    res = plan(sc, 0, horizon, FAST)
    heuristics = {
        name: run_episode(sc, pol, 0, horizon).summary
        for name, pol in uavopt.policies.POLICIES.items()
    }
    assert all(res.summary["return"] >= h["return"] - 1e-9 for h in heuristics.values())
    assert res.summary["cost"] <= heuristics["kmeans"]["cost"]
    assert len(res.candidates) == 3 and res.trajectory in res.candidates
    assert res.summary["return"] == max(res.candidates.values())
    assert all(row["status"] == "infeasible" for row in res.slots if res.trajectory == "plan")


def test_planner_guard_takes_the_better_heuristic_episode(monkeypatch):
    """A bad plan (every window sends the UAVs to a corner) is replaced by the best
    candidate, whose summary and rows the result then carries."""
    import dataclasses

    import solvers.planner as P

    real = P.solve_window

    def to_the_corner(*args, **kwargs):
        wp = real(*args, **kwargs)
        pos = wp.positions.copy()
        pos[1:, :, :2] = 0.0
        return dataclasses.replace(wp, positions=pos)

    monkeypatch.setattr(P, "solve_window", to_the_corner)
    sc = uavopt.load_scenario("calibrated-v1", n_mt=6)
    cfg = PlannerConfig(completion="greedy", max_iter=20, baselines=("kmeans",))
    res = plan(sc, 1, 5, cfg)
    assert set(res.candidates) == {"plan", "kmeans+completion", "kmeans"}
    assert res.trajectory != "plan" and res.candidates["plan"] < res.summary["return"]
    assert res.summary["return"] == max(res.candidates.values())
    assert res.candidates[res.trajectory] == res.summary["return"]
    assert len(res.slots) == 5 and res.uav_path.shape == (6, sc.n_uav, 3)
    bare = plan(sc, 1, 5, dataclasses.replace(cfg, baselines=()))
    assert bare.trajectory == "plan" and set(bare.candidates) == {"plan"}
    assert bare.summary["return"] == res.candidates["plan"]
    with pytest.raises(ValueError, match="baselines"):
        PlannerConfig(baselines=("kmean",))


def test_mpc_feasible_and_no_worse_than_kmeans(monkeypatch):
    import solvers.planner

    def clairvoyance(*args, **kwargs):
        raise AssertionError("MPC read the future")

    monkeypatch.setattr(solvers.planner, "exogenous", clairvoyance)
    sc = uavopt.load_scenario("calibrated-v1")
    res = mpc(sc, 2, 8, PlannerConfig(completion="greedy", max_iter=80, window=6, replan_every=3))
    assert not res.clairvoyant
    _no_violation_but_unreachable_semantics(res)
    assert len(res.solver_status) == 3  # re-planned at slots 0, 3, 6
    assert np.isfinite(res.relaxed_cost) and res.slack_used >= 0
    km = run_episode(sc, uavopt.policies.kmeans_hover, 2, 8).summary
    assert res.summary["cost"] <= km["cost"] + 1e-9


def test_full_horizon_program_and_paper_preset():
    sc = uavopt.load_scenario("paper-v1")
    res = plan(sc, 0, 4, PlannerConfig(completion="exact", segment=None, max_iter=80))
    assert res.summary["violations"] - res.summary["v_semantic"] == 0
    assert len(res.solver_status) == 1


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="completion"):
        PlannerConfig(completion="best")
    with pytest.raises(ValueError, match="window"):
        PlannerConfig(window=0)
    with pytest.raises(ValueError, match="replan_every"):
        PlannerConfig(window=3, replan_every=4)
    with pytest.raises(ValueError, match="objective_scale"):
        PlannerConfig(objective_scale=-1.0)
    with pytest.raises(ValueError, match="linear_solver"):
        PlannerConfig(linear_solver="lu")


def test_solve_cli_writes_and_resumes(tmp_path, capsys):
    args = ["solve", "--method", "greedy", "--seeds", "0-1", "--horizon", "3", "--out"]
    main([*args, str(tmp_path), "--quiet"])
    (summary,) = tmp_path.glob("calibrated-v1_greedy_*.csv")
    csv = summary.read_text().splitlines()
    assert len(csv) == 3 and "cost" in csv[0].split(",")
    (ep_dir,) = (tmp_path / "episodes").iterdir()
    first = json.loads((ep_dir / "seed_0.json").read_text())
    want = run_episode(uavopt.load_scenario("calibrated-v1"), uavopt.policies.greedy, 0, 3)
    assert first["cost"] == pytest.approx(want.summary["cost"], rel=1e-12)
    assert (tmp_path / f"{summary.stem}_seed0_paths.png").exists()
    slots = json.loads((ep_dir / "seed_1_slots.json").read_text())
    assert [s["slot"] for s in slots] == [0, 1, 2]
    assert sum(s["cost"] for s in slots) == pytest.approx(
        json.loads((ep_dir / "seed_1.json").read_text())["cost"], rel=1e-12
    )
    # a finished seed is not recomputed: tamper with it and see it come back unchanged
    first["cost"] = 123.0
    (ep_dir / "seed_0.json").write_text(json.dumps(first))
    main([*args, str(tmp_path)])
    out = capsys.readouterr().out
    assert "123" in out
    rows = summary.read_text().splitlines()
    assert rows[1].split(",")[rows[0].split(",").index("cost")] == "123.0"


def test_solve_cli_nsga2_and_mpc_run(tmp_path):
    main(
        [
            "solve",
            "--method",
            "nsga2",
            "--seeds",
            "0",
            "--horizon",
            "2",
            "--pop-size",
            "8",
            "--generations",
            "3",
            "--out",
            str(tmp_path),
            "--quiet",
        ]
    )
    main(
        [
            "solve",
            "--method",
            "mpc",
            "--seeds",
            "0",
            "--horizon",
            "5",
            "--window",
            "3",
            "--replan-every",
            "2",
            "--max-iter",
            "40",
            "--out",
            str(tmp_path),
            "--quiet",
        ]
    )
    for method in ("nsga2", "mpc"):
        assert len(list(tmp_path.glob(f"calibrated-v1_{method}_*.csv"))) == 1


def test_solve_cli_bad_flags(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["solve", "--method", "mpc", "--window", "0"])
    assert exc.value.code == 2
    assert "window" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["solve", "--method", "mpc", "--window", "3"])  # default --replan-every 5
    assert "--replan-every (must be <= window)" in capsys.readouterr().err


@pytest.mark.parametrize(
    "method, flight",
    [("kmeans-completed", "kmeans"), ("kmeans-high-completed", "kmeans-high")],
)
def test_kmeans_completed_flies_kmeans_and_completes_each_slot_no_worse(method, flight):
    """kmeans(-high)-completed: the heuristic's path, each slot completed by
    solve_slot; with the exact completion every slot costs at most the heuristic's
    own decision there."""
    from solvers.episodes import solve_episode

    sc = uavopt.load_scenario("calibrated-v1")
    cfg = PlannerConfig(completion="exact")
    row, slots, uav, _mt, _planned = solve_episode(sc, method, 1, 4, {"planner": cfg})
    km = run_episode(sc, uavopt.policies.POLICIES[flight], 1, 4, record=True)
    np.testing.assert_allclose(uav, km.uav_path, atol=1e-9)
    assert row["completion"] == "exact"
    for mine, theirs in zip(slots, km.slots, strict=True):
        if theirs["similarity"] >= sc.delta_th:
            assert mine["cost"] <= theirs["cost"] + 1e-9


def test_solve_cli_keys_cover_the_completion(tmp_path):
    """Two kmeans-completed runs that differ only in --completion write (and cache)
    different files: the run's key covers every option the method reads."""
    for completion in ("greedy", "exact"):
        main(["solve", "--method", "kmeans-completed", "--completion", completion, "--seeds",
              "0", "--horizon", "2", "--out", str(tmp_path), "--quiet"])  # fmt: skip
    import csv

    files = sorted(tmp_path.glob("*kmeans-completed_*.csv"))
    rows = [r for f in files for r in csv.DictReader(f.open())]
    assert sorted(r["completion"] for r in rows) == ["exact", "greedy"]


@pytest.mark.parametrize("better", ["shift", "heuristic"])
def test_mpc_keeps_the_start_with_the_better_window_score(monkeypatch, better):
    """With both warm starts, each re-plan executes the plan of the lower relaxed
    objective + slack penalty: with a window solver that returns its start as the
    plan and scores the preferred start lower, the episode is that start's alone."""
    import solvers.planner
    from solvers.window_nlp import WindowPlan

    kinds = []

    def fake(sc, config, q0, battery, mt_pos, bits, weights, guess_q, guess_i):
        h = mt_pos.shape[0]
        heur_q, _ = solvers.planner._heuristic_guess(sc, q0, mt_pos, bits)
        kind = "heuristic" if np.array_equal(guess_q, heur_q) else "shift"
        kinds.append(kind)
        score = 1.0 if kind == better else 2.0
        return WindowPlan(np.array(guess_q), np.array(guess_i), np.zeros(h), score,
                          np.zeros(h), np.zeros((h, sc.n_uav)), "fake", 1, 0.0)  # fmt: skip

    monkeypatch.setattr(solvers.planner, "solve_window", fake)
    sc = uavopt.load_scenario("calibrated-v1")

    def run(starts):
        kinds.clear()
        cfg = PlannerConfig(completion="greedy", window=4, replan_every=2, mpc_starts=starts)
        return mpc(sc, 1, 7, cfg)

    both = run(("shift", "heuristic"))
    # re-plans at slots 0, 2, 4, 6: the first from k-means alone, then both starts
    assert kinds == ["heuristic"] + ["shift", "heuristic"] * 3
    assert both.iterations == [1, 2, 2, 2]
    alone = run((better,))
    assert np.array_equal(both.uav_path, alone.uav_path)
    other = run(("heuristic",) if better == "shift" else ("shift",))
    assert not np.array_equal(both.uav_path, other.uav_path)  # the choice mattered
    with pytest.raises(ValueError, match="mpc_starts"):
        PlannerConfig(mpc_starts=("shifted",))


@pytest.mark.slow
def test_mpc_with_both_starts_beats_kmeans_where_the_shifted_start_alone_lost():
    """calibrated-v1, M = 8, seed 1 (docs/history.md): single-start MPC -150, k-means
    -68.6, both starts +31."""
    sc = uavopt.load_scenario("calibrated-v1", n_mt=8)
    km = run_episode(sc, uavopt.policies.kmeans_hover, 1).summary
    res = mpc(sc, 1, None, PlannerConfig())
    assert res.summary["return"] > km["return"] + 50
    assert res.summary["cost"] < km["cost"]


def test_plan_status_says_where_ipopt_stopped_at_its_cap_or_failed():
    """A window at IPOPT's iteration cap makes the episode ``limit``, a failed one
    ``failed`` (the episode is still executed slot by slot); solved windows leave it
    ``feasible``. The episode row of ``solve_episode`` carries the status."""
    from solvers.episodes import solve_episode
    from solvers.nsga2 import NSGA2Config
    from solvers.result import Status
    from solvers.window_nlp import ipopt_outcome

    sc = uavopt.load_scenario("calibrated-v1")
    fast = {"completion": "greedy", "window": 4, "replan_every": 2}
    capped = mpc(sc, 0, 4, PlannerConfig(max_iter=1, **fast))
    assert set(capped.solver_status) == {"Maximum_Iterations_Exceeded"}
    assert capped.status == Status.LIMIT and json.loads(capped.to_json())["status"] == "limit"
    assert len(capped.slots) == 4  # executed all the same
    solved = mpc(sc, 0, 4, PlannerConfig(**fast))
    assert {ipopt_outcome(s) for s in solved.solver_status} == {Status.FEASIBLE}
    assert solved.status == Status.FEASIBLE

    failed = dataclasses.replace(solved, solver_status=["Solve_Succeeded", "Restoration_Failed"])
    assert failed.status == Status.FAILED
    both = dataclasses.replace(solved, solver_status=["Maximum_Iterations_Exceeded",
                                                      "Invalid_Number_Detected"])  # fmt: skip
    assert both.status == Status.FAILED
    for st in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
        assert ipopt_outcome(st) == Status.FEASIBLE
    for st in ("Maximum_Iterations_Exceeded", "Maximum_WallTime_Exceeded"):
        assert ipopt_outcome(st) == Status.LIMIT
    for st in ("Infeasible_Problem_Detected", "NonIpopt_Exception_Thrown", "User_Requested_Stop"):
        assert ipopt_outcome(st) == Status.FAILED

    options = {"planner": PlannerConfig(max_iter=1, **fast), "nsga2": NSGA2Config()}
    row = solve_episode(sc, "mpc", 0, 4, options)[0]
    assert row["status"] == "limit"
