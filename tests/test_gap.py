"""Per-slot certified gaps along a policy's own trajectory."""

import numpy as np
import pytest

import uavopt
from solvers.gap import slot_gaps
from uavopt.rollout import run_episode


def test_slot_gaps_of_heuristics_are_certified():
    sc = uavopt.load_scenario("calibrated-v1", n_mt=6)
    counted = 0
    for policy in (uavopt.policies.greedy, uavopt.policies.kmeans_hover):
        res = slot_gaps(sc, policy, seed=1, horizon=4)
        ok = res.policy_semantic_ok & np.array([s != "infeasible" for s in res.status])
        # where the policy meets δ_th it is a feasible point of the slot problem
        assert np.all(res.bound[ok] <= res.best_cost[ok] + 1e-9)
        assert np.all(res.best_cost[ok] <= res.policy_cost[ok] + 1e-9)
        s = res.summary()
        assert s["slots"] == int(ok.sum())
        assert s["gap"] >= -1e-9 if ok.any() else np.isnan(s["gap"])  # none counted: no gap
        counted += int(ok.sum())
        # the per-slot rows: a gap where the slot is counted, none (a note) elsewhere
        rows = res.rows()
        assert [not r["gap_note"] for r in rows] == list(ok)
        assert all(np.isnan(r["gap"]) for r, k in zip(rows, ok, strict=True) if not k)
        # the episode follows the policy: its costs are those of run_episode
        ep = run_episode(sc, policy, 1, 4)
        np.testing.assert_allclose(res.policy_cost.sum(), ep.summary["cost"], rtol=1e-12)
    assert counted > 0  # k-means meets δ_th in some slots: a gap is checked


def test_gap_cli_certified_gaps_table_csv_plot_and_resume(tmp_path, capsys):
    """``uavopt gap`` for a heuristic and a shipped learned policy: the
    horizon bound lies below the policy's Σ C, both gaps are >= 0, the per-slot CSV
    has every slot, the figure is written, and a rerun reuses the finished episode."""
    import csv

    from uavopt.cli import main

    out = tmp_path / "g"
    for policy in ("kmeans", "han-matd3-uavopt-v3"):
        main(["gap", "--policy", policy, "--seeds", "0", "--horizon", "4", "--time-limit",
              "0.5", "--out", str(out), "--quiet"])  # fmt: skip
    printed = capsys.readouterr().out
    for policy in ("kmeans", "han-matd3-uavopt-v3"):
        (summary,) = out.glob(f"calibrated-v1_{policy}_*_gap.csv")
        row = next(csv.DictReader(open(summary)))
        assert float(row["horizon_bound"]) <= float(row["policy_cost"])
        assert float(row["optimality_gap"]) >= 0.0
        if int(row["slots"]):
            assert float(row["decision_gap"]) >= 0.0
        stem = summary.name.removesuffix("_gap.csv")
        slots = list(csv.DictReader(open(out / f"{stem}_slots_seed0.csv")))
        assert [int(r["slot"]) for r in slots] == [0, 1, 2, 3]
        assert all(float(r["bound"]) <= float(r["best_cost"]) + 1e-12 for r in slots)
        assert (out / f"{stem}_gap.png").stat().st_size > 1000
        assert f"wrote {out / stem}_gap.png" in printed
    before = (out / "episodes").rglob("seed_0.json")
    cached = {p: p.read_text() for p in before}
    main(["gap", "--policy", "kmeans", "--seeds", "0", "--horizon", "4", "--time-limit", "0.5",
          "--out", str(out), "--quiet"])  # fmt: skip
    assert all(p.read_text() == text for p, text in cached.items())


def test_gap_cli_node_limit_gives_its_own_files_and_rejects_bad_values(tmp_path, capsys):
    """``--node-limit`` runs the slot solves without a clock (its results in their own
    files, not those of a --time-limit run) and a bad value is named."""
    import csv

    from uavopt.cli import main

    out = tmp_path / "g"
    base = ["gap", "--policy", "kmeans", "--seeds", "0", "--horizon", "3", "--out", str(out),
            "--quiet"]  # fmt: skip
    main([*base, "--node-limit", "5"])
    main([*base, "--node-limit", "5"])  # reused, not a second file
    main([*base, "--time-limit", "0.5"])
    summaries = sorted(out.glob("calibrated-v1_kmeans_*_gap.csv"))
    assert len(summaries) == 2
    for s in summaries:
        row = next(csv.DictReader(open(s)))
        assert float(row["horizon_bound"]) <= float(row["policy_cost"])
    with pytest.raises(SystemExit):
        main([*base, "--node-limit", "0"])
    assert "--node-limit must be an integer >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*base, "--node-limit", "5", "--time-limit", "2"])
    assert "not both" in capsys.readouterr().err
