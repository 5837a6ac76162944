"""The plateau rule of rl.curves on hand-made curves."""

import numpy as np
import pytest

from rl.curves import plateau


def _rows(returns, dt=60.0, every=10_000):
    return [
        {"env_steps": (i + 1) * every, "wall_s": (i + 1) * dt, "return": r}
        for i, r in enumerate(returns)
    ]


def test_rising_curve_reaches_ninety_percent_of_its_final_level():
    # start -600, level mean(-410, -400, -390) = -400; threshold -600 + 0.9*200 = -420
    p = plateau(_rows([-600, -500, -430, -415, -410, -400, -390]))
    assert p.level == pytest.approx(-400)
    assert p.threshold == pytest.approx(-420)
    assert (p.env_steps, p.wall_s) == (40_000, 240.0)  # -415 is the first >= -420
    assert p.stable == 1.0 and p.improved


def test_a_dip_after_the_plateau_lowers_stability_not_the_time():
    p = plateau(_rows([-600, -410, -560, -405, -400, -395]))
    assert p.env_steps == 20_000
    assert p.stable == pytest.approx(3 / 4)


def test_a_curve_that_never_improves_reports_its_first_evaluation():
    p = plateau(_rows([-400, -450, -500, -480, -470]))
    assert not p.improved and p.env_steps == 10_000


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="last=3"):
        plateau(_rows([-1, -2, -3]))
    with pytest.raises(ValueError, match="frac"):
        plateau(_rows([-1, -2, -3, -4, -5]), frac=0)


def test_workers_claim_a_run_folder_once(tmp_path):
    import subprocess
    import sys

    from benchmarks.rl_curves import LOCK, _claim

    run = tmp_path / "han-matd3_calibrated-v1_seed0"
    assert _claim(run)
    assert not _claim(run)  # held by a live process (this one)
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    (run / LOCK).write_text(done.stdout.strip())  # a worker that has exited
    assert _claim(run)
    assert (run / LOCK).read_text() == str(__import__("os").getpid())


def test_a_claimed_run_is_released_however_its_block_ends(tmp_path, capsys):
    from benchmarks.rl_curves import LOCK, _claim, _claimed

    run = tmp_path / "han-matd3_calibrated-v1_seed0"
    with pytest.raises(RuntimeError), _claimed(run) as mine:
        assert mine and (run / LOCK).exists()
        raise RuntimeError("a failed training")
    assert not (run / LOCK).exists()
    assert _claim(run)  # held now: a second worker is told so and keeps the lock
    with _claimed(run) as mine:
        assert not mine
    assert (run / LOCK).exists() and "another worker is on it" in capsys.readouterr().out


def test_benchmark_ci_is_the_student_t_half_width():
    from benchmarks.rl_curves import ci95

    # squared deviations 1, 0, 1, 0.5, 0.5: sd sqrt(3/4); t(0.975, 4) = 2.7764451
    x = [1.0, 2.0, 3.0, 2.0 + 0.5**0.5, 2.0 - 0.5**0.5]
    assert ci95(x) == pytest.approx(2.7764451 * 0.75**0.5 / 5**0.5, rel=1e-6)
    assert np.isnan(ci95([1.0]))


def test_a_tested_run_is_published_whole_and_checkpoints_stay_behind(tmp_path):
    from benchmarks.rl_curves import PUBLISHED, publish

    run = tmp_path / "runs" / "matd3_uavopt-v1_calibrated-v1_seed0"
    run.mkdir(parents=True)
    for name in (*PUBLISHED, "checkpoint.pt", "best.pt"):
        (run / name).write_text(name)
    dest = tmp_path / "done" / run.name
    publish(run, dest)
    assert sorted(p.name for p in dest.iterdir()) == sorted(PUBLISHED)
    assert (dest / "test.csv").read_text() == "test.csv"


def test_the_exact_completion_row_needs_every_tested_run(tmp_path):
    from benchmarks.rl_curves import tested_runs

    runs = []
    for seed in range(2):
        run = tmp_path / f"slot-han-matd3_uavopt-v6_calibrated-v1_seed{seed}"
        run.mkdir()
        (run / "test.csv").write_text(f"seed,return\n0,{seed}\n")
        runs.append(run)
    (runs[0] / "test_exact.csv").write_text("seed,return,completion\n0,5,exact\n")
    assert list(tested_runs(runs, "slot-han-matd3")) == ["slot-han-matd3"]
    (runs[1] / "test_exact.csv").write_text("seed,return,completion\n0,7,exact\n")
    rows = tested_runs(runs, "slot-han-matd3")
    assert [[r["return"] for r in run] for run in rows["slot-han-matd3, exact completion"]] == [
        [5.0],
        [7.0],
    ]
    assert tested_runs([tmp_path / "untested"], "slot-han-matd3") == {}


def test_only_a_slot_hybrid_is_tested_with_the_exact_completion(tmp_path):
    import shutil
    from importlib import resources

    from benchmarks.rl_curves import test_policy

    run = tmp_path / "han-matd3_uavopt-v6_calibrated-v1_seed0"
    run.mkdir()
    shutil.copy(resources.files("rl") / "policies" / "han-matd3-calibrated-v2.pt", run / "best.pt")
    with pytest.raises(SystemExit, match=r"not a slot hybrid.*allocation="):
        test_policy(run, [0], "exact")
    with pytest.raises(SystemExit, match="--completion: 'greedy'; allowed: exact"):
        test_policy(run, [0], "greedy")
    assert not (run / "test_exact.csv").exists()


def test_the_exact_pass_skips_what_it_cannot_or_need_not_test(tmp_path, capsys):
    import argparse

    from benchmarks.rl_curves import exact

    out, done = tmp_path / "runs", tmp_path / "done"
    name = "slot-han-matd3_uavopt-v6_calibrated-v1_seed{}"
    (done / name.format(0)).mkdir(parents=True)
    (done / name.format(0) / "test_exact.csv").write_text("seed\n0\n")
    args = argparse.Namespace(
        algos="han-matd3,slot-han-matd3", preset="uavopt-v6", seeds="0-1", test_seeds="0",
        out=str(out), done=str(done),
    )  # fmt: skip
    exact(args)  # seed 0 is done, seed 1 is not finished: nothing runs
    said = capsys.readouterr().out
    assert "skip han-matd3: not a slot hybrid" in said
    assert name.format(0) not in said and f"skip {name.format(1)}: not finished" in said
    (done / name.format(1)).mkdir()
    (done / name.format(1) / "test.csv").write_text("seed\n0\n")
    exact(args)  # seed 1 tested, its checkpoints not here (a fresh checkout)
    assert f"skip {name.format(1)}: no best.pt" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="--algos: taught-han-matd3: "):
        exact(argparse.Namespace(**{**vars(args), "algos": "taught-han-matd3"}))
