"""``uavopt compare``: one table of every policy on the same seeds, the
certified horizon bound below every one of them, and a rerun that reuses the work."""

import csv

from uavopt.cli import main


def test_compare_table_bound_csv_plot_and_resume(tmp_path, capsys):
    args = ["compare", "--methods", "kmeans,greedy,han-matd3-uavopt-v3", "--seeds", "0-1",
            "--horizon", "3", "--out", str(tmp_path)]  # fmt: skip
    main(args)
    printed = capsys.readouterr().out
    assert "horizon lower bound (certified" in printed and "±" in printed
    found = tmp_path.glob("calibrated-v1_compare_*.csv")
    (rows_csv,) = [p for p in found if "summary" not in p.name]
    rows = list(csv.DictReader(open(rows_csv)))
    assert sorted({r["method"] for r in rows}) == ["greedy", "han-matd3-uavopt-v3", "kmeans"]
    assert len(rows) == 6
    for r in rows:  # the bound holds for every policy, seed by seed
        assert float(r["horizon_bound"]) <= float(r["cost"])
        assert float(r["gap_to_bound"]) >= 0.0
    summary = list(csv.DictReader(open(rows_csv.with_name(rows_csv.stem + "_summary.csv"))))
    assert [s["method"] for s in summary] == ["kmeans", "greedy", "han-matd3-uavopt-v3"]
    assert all(int(s["seeds"]) == 2 and "cost_ci95" in s for s in summary)
    assert rows_csv.with_name(rows_csv.stem + "_compare.png").stat().st_size > 1000
    cached = {p: p.read_text() for p in (tmp_path / "episodes").rglob("seed_*.json")}
    assert len(cached) == 6
    main([*args, "--quiet"])  # the same command: every episode reused
    assert {p: p.read_text() for p in (tmp_path / "episodes").rglob("seed_*.json")} == cached
