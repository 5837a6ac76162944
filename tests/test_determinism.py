"""Same command, same numbers: ``uavopt compare`` rerun in fresh processes writes the
same CSVs (wall times aside), the CPU kernels are pinned before numpy loads, an
IPOPT window's plan does not depend on the solves before it, and a Ctrl-C during an
IPOPT solve stops the planner with :class:`KeyboardInterrupt`.

The ``slow`` test regenerates the README's compare table and diffs it against the
committed CSV (:data:`COMPARE_DIR`).
"""

import csv
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import uavopt
from solvers.planner import PlannerConfig, _heuristic_guess, exogenous, mpc
from solvers.window_nlp import solve_window, window_nlp
from uavopt.kernels import NATIVE_ENV, kernel_env

ROOT = Path(__file__).resolve().parents[1]
#: where the README's compare table lives (the CSVs of
#: ``uavopt compare --scenario calibrated-v1 --seeds 0-2``)
COMPARE_DIR = ROOT / "benchmarks" / "results" / "compare"
#: the command that regenerates it (``--out`` and ``--quiet`` added by the test)
COMPARE_ARGS = ["compare", "--scenario", "calibrated-v1", "--seeds", "0-2"]
#: columns that are wall times, the only ones allowed to differ between two runs
TIME_COLUMNS = ("time", "time_ci95")
#: a short compare with every kind of method: heuristic, NSGA-II, MPC, the planner
#: and a slot hybrid (torch and solve_slot), small budgets (--quick: small NSGA-II)
SHORT_ARGS = ["compare", "--quick", "--seeds", "0-1", "--horizon", "12", "--methods",
              "kmeans,nsga2,mpc,planner,slot-han-matd3-calibrated-v1"]  # fmt: skip


def _uavopt(args: list[str], out: Path, env: dict[str, str] | None = None) -> None:
    """``uavopt ARGS --out OUT --quiet`` in a fresh interpreter (as the console script
    runs it: ``uavopt`` imported first)."""
    done = subprocess.run(
        [sys.executable, "-m", "uavopt.cli", *args, "--out", str(out), "--quiet"],
        capture_output=True, text=True, env=env, cwd=out.parent, timeout=3000,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]


def _table(path: Path) -> list[list[str]]:
    """The cells of a CSV as written, without the wall-time columns."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    keep = [i for i, name in enumerate(rows[0]) if name not in TIME_COLUMNS]
    return [[row[i] for i in keep] for row in rows]


def _csvs(folder: Path) -> dict[str, Path]:
    return {p.name: p for p in sorted(folder.glob("*.csv"))}


def test_compare_reruns_to_the_same_csvs(tmp_path):
    """Two fresh processes, the second with one BLAS/OpenMP/MKL thread: the same
    files, every cell but the wall times the same bytes."""
    first, second = tmp_path / "first", tmp_path / "second"
    _uavopt(SHORT_ARGS, first)
    one_thread = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                  "OPENBLAS_NUM_THREADS": "1"}  # fmt: skip
    _uavopt(SHORT_ARGS, second, env=one_thread)
    a, b = _csvs(first), _csvs(second)
    assert sorted(a) == sorted(b) and len(a) == 2  # the rows and the summary
    for name in a:
        ta, tb = _table(a[name]), _table(b[name])
        assert len(ta) > 1
        assert ta == tb, name


def test_kernels_are_pinned_before_numpy_loads():
    """``import uavopt`` first sets every kernel variable of :func:`kernel_env` (so
    numpy, torch, MKL and OpenBLAS load pinned); with ``UAVOPT_NATIVE_KERNELS=1`` it
    sets none. A variable the user set is kept."""
    probe = (
        "import json, os, uavopt, numpy; from uavopt.kernels import numpy_pinned, _AVX2_ENV; "
        "keys = ['NPY_DISABLE_CPU_FEATURES', *_AVX2_ENV]; "
        "print(json.dumps([numpy_pinned(), {k: os.environ.get(k) for k in keys}]))"
    )
    clean = {k: v for k, v in os.environ.items() if k not in kernel_env() and k != NATIVE_ENV}
    want = kernel_env()

    def run(env):
        out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                             env=env, check=True).stdout  # fmt: skip
        return json.loads(out)

    pinned, values = run(clean)
    assert pinned
    assert {k: v for k, v in values.items() if v is not None} == want
    _, native = run({**clean, NATIVE_ENV: "1"})
    assert all(v is None for v in native.values())
    if want:
        key = "NPY_DISABLE_CPU_FEATURES"
        _, mine = run({**clean, key: want[key].split()[0]})
        assert mine[key] == want[key].split()[0]


def _window_inputs(sc, seed, h):
    exo = exogenous(sc, seed, h)
    q0 = exo.state0.uav_pos
    guess = _heuristic_guess(sc, q0, exo.mt_pos, exo.task_bits)
    return (q0, exo.state0.battery, exo.mt_pos, exo.task_bits, np.ones(h), *guess)


def test_a_window_plan_does_not_depend_on_earlier_solves():
    """The same window solved first, after another window and again gives the same
    bits (no IPOPT state carried from one solve to the next)."""
    sc = uavopt.load_scenario("calibrated-v1")
    config = PlannerConfig()
    a, b = _window_inputs(sc, 0, 6), _window_inputs(sc, 1, 6)
    first = solve_window(sc, config, *a)
    other = solve_window(sc, config, *b)
    again = solve_window(sc, config, *a)
    assert not np.array_equal(first.positions, other.positions)
    for name in ("positions", "serve", "slack", "slot_costs", "uav_energy"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name), name)
    assert (first.status, first.iterations) == (again.status, again.iterations)


#: a window NLP that IPOPT takes hundreds of iterations (seconds) to solve
SLOW_SCENARIO = {"n_mt": 20}
SLOW_CONFIG = PlannerConfig(window=10, tol=1e-14, max_iter=100_000, acceptable_iter=100_000,
                            mpc_starts=("heuristic",))  # fmt: skip


def _interrupt_during(call, delay: float = 0.5) -> list[bool]:
    """Run ``call()`` with a SIGINT sent to this process from a thread after
    ``delay`` [s]; returns ``[True]`` if ``call`` returned normally. The signal has
    been delivered before this returns (a KeyboardInterrupt after the call returned
    then still reaches ``pytest.raises``, and the returned flag tells it apart)."""
    returned: list[bool] = []
    timer = threading.Timer(delay, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        call()
        returned.append(True)
    finally:
        timer.join()
    return returned


def test_sigint_during_ipopt_raises_keyboard_interrupt_in_the_planner():
    """CasADi stops IPOPT on Ctrl-C and drops the KeyboardInterrupt; the window
    solve raises it again, so MPC stops instead of executing an interrupted plan.
    The SIGINT handler is the same afterwards."""
    sc = uavopt.load_scenario("calibrated-v1", **SLOW_SCENARIO)
    window_nlp(sc, SLOW_CONFIG.window, SLOW_CONFIG)  # built before the clock starts
    handler = signal.getsignal(signal.SIGINT)
    returned: list[bool] = []
    with pytest.raises(KeyboardInterrupt):
        returned = _interrupt_during(lambda: mpc(sc, 0, 3, SLOW_CONFIG))
    assert not returned, "MPC finished before the SIGINT: the NLP is not slow enough"
    assert signal.getsignal(signal.SIGINT) is handler


@pytest.mark.slow
def test_compare_regenerates_the_committed_table(tmp_path):
    """``uavopt compare --scenario calibrated-v1 --seeds 0-2`` (the README's table)
    gives the committed CSVs: the same rows, every cell but the wall times the same."""
    committed = _csvs(COMPARE_DIR)
    assert committed, f"no CSV in {COMPARE_DIR}"
    out = tmp_path / "compare"
    _uavopt(COMPARE_ARGS, out)
    fresh = _csvs(out)

    def kind(name: str) -> str:
        return "summary" if name.endswith("_summary.csv") else "rows"

    by_kind = {kind(n): p for n, p in fresh.items()}
    for name, path in committed.items():
        want, got = _table(path), _table(by_kind[kind(name)])
        header = want[0]
        missing = [c for c in header if c not in got[0]]
        assert not missing, f"{name}: columns {missing} not written any more"
        cols = [got[0].index(c) for c in header]
        got = [[row[i] for i in cols] for row in got]
        for w, g in zip(want, got, strict=True):
            assert w == g, f"{name}: {w[:2]}: committed {w} regenerated {g}"
