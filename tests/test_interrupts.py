"""Ctrl-C (SIGINT) during a real ``uavopt`` process: exit 130, every finished episode
kept, no partial one stored, and a rerun that ends with the numbers of an
uninterrupted run (docs/cache.md).

Each test starts the command in a subprocess (``python -m uavopt.cli``, as the
console script runs), waits until it is working (its progress on stderr, or a file
it writes), sends SIGINT, and then checks the exit status and the cache. The wait
for the exit has a generous limit: it detects a command that ignores the signal (it
would run on to its end, exit 0, or hang), it does not measure speed.
"""

import csv
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from uavopt.cache import CACHED, check_row, load_record
from uavopt.cli import main

#: the longest a test waits for the command to start working, or to exit after SIGINT
#: (a hang detector; these commands stop well within a few seconds)
START_S, EXIT_S = 180.0, 30.0


class Running:
    """A ``uavopt`` subprocess whose stderr is collected as it comes."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uavopt.cli", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=cwd,
        )  # fmt: skip
        self.err = b""
        self._lock = threading.Lock()
        self._threads = [threading.Thread(target=self._read, args=(s, i), daemon=True)
                         for i, s in enumerate((self.proc.stdout, self.proc.stderr))]  # fmt: skip
        self.out = b""
        for t in self._threads:
            t.start()

    def _read(self, stream, which: int) -> None:
        for chunk in iter(lambda: os.read(stream.fileno(), 4096), b""):
            with self._lock:
                if which:
                    self.err += chunk
                else:
                    self.out += chunk

    def wait_for(self, ready) -> None:
        """Until ``ready(stderr text)`` is true; fails if the process ends first."""
        deadline = time.monotonic() + START_S
        while time.monotonic() < deadline:
            with self._lock:
                text = self.err.decode(errors="replace")
            if ready(text):
                return
            if self.proc.poll() is not None:
                pytest.fail(f"ended (exit {self.proc.returncode}) before it was "
                            f"interrupted:\n{text[-2000:]}")  # fmt: skip
            time.sleep(0.05)
        self.proc.kill()
        pytest.fail("never got to work")

    def interrupt(self) -> int:
        """SIGINT; the exit status (the process is killed if it does not exit)."""
        self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(timeout=EXIT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            pytest.fail(f"still running {EXIT_S:.0f} s after SIGINT")
        for t in self._threads:
            t.join(5)
        return rc

    @property
    def stderr(self) -> str:
        return self.err.decode(errors="replace")


def _slots_done(desc: str, text: str) -> int:
    """The last count of slots done on the tqdm bar ``desc`` in ``text``."""
    counts = re.findall(rf"{re.escape(desc)}: +\d+%\|[^|]*\| *(\d+)/\d+", text)
    return int(counts[-1]) if counts else -1


def _check_cache(folder: Path, seeds_at_least: int) -> list[dict]:
    """Every stored episode is whole (reads back, a finished status) and nothing
    half-written is left; at least ``seeds_at_least`` of them."""
    rows = []
    for path in folder.rglob("*.json"):
        row = load_record(path)
        assert row is not None, path
        if isinstance(row, dict) and "status" in row:  # an episode's row (not per-slot rows)
            check_row(row, ("cost", "return"))
            assert row["status"] in CACHED
            rows.append(row)
    assert not [p for p in folder.rglob("*") if p.name.endswith((".tmp", ".corrupt"))]
    assert len(rows) >= seeds_at_least
    return rows


def _numbers(path: Path) -> list[dict]:
    """A CSV's rows without the wall-time columns."""
    rows = csv.DictReader(open(path))
    return [{k: v for k, v in r.items() if "time" not in k and k != "wall_s"} for r in rows]


def _interrupted(rc: int, run: Running) -> None:
    assert rc == 130, run.stderr[-2000:]
    assert "uavopt: interrupted" in run.stderr and "Traceback" not in run.stderr


# -- compare and solve: SIGINT while MPC solves ------------------------------------

MPC_HORIZON = 6


def test_sigint_during_an_mpc_episode_of_compare(tmp_path):
    args = ["compare", "--methods", "mpc", "--seeds", "0-1", "--horizon", str(MPC_HORIZON)]
    run = Running([*args, "--out", str(tmp_path / "a")], tmp_path)
    # seed 0 finished, seed 1 being solved (its IPOPT windows or its completion)
    run.wait_for(lambda text: _slots_done("mpc", text) > MPC_HORIZON)
    _interrupted(run.interrupt(), run)
    kept = _check_cache(tmp_path / "a" / "episodes", 1)
    assert {r["seed"] for r in kept} == {0}  # seed 1 was not finished
    # the one line on stderr says how many finished episodes are kept, and where
    where = re.search(r"kept (\d+) of 2 episodes in (\S+)", run.stderr)
    assert where and len(list(Path(where[2]).glob("seed_*.json"))) == int(where[1]) == len(kept)
    main([*args, "--quiet", "--out", str(tmp_path / "a")])  # resumes
    main([*args, "--quiet", "--out", str(tmp_path / "b")])  # uninterrupted
    (a,) = [p for p in (tmp_path / "a").glob("*_compare_*.csv") if "summary" not in p.name]
    (b,) = [p for p in (tmp_path / "b").glob("*_compare_*.csv") if "summary" not in p.name]
    assert _numbers(a) == _numbers(b)


def test_sigint_during_uavopt_solve_mpc(tmp_path):
    args = ["solve", "--method", "mpc", "--seeds", "0-2", "--horizon", str(MPC_HORIZON),
            "--window", "3", "--replan-every", "3"]  # fmt: skip
    run = Running([*args, "--out", str(tmp_path / "a")], tmp_path)
    run.wait_for(lambda text: _slots_done("solve mpc", text) > MPC_HORIZON)
    _interrupted(run.interrupt(), run)
    _check_cache(tmp_path / "a" / "episodes", 1)
    main([*args, "--quiet", "--out", str(tmp_path / "a")])
    main([*args, "--quiet", "--out", str(tmp_path / "b")])
    (a,) = (tmp_path / "a").glob("calibrated-v1_mpc_*.csv")
    (b,) = (tmp_path / "b").glob("calibrated-v1_mpc_*.csv")
    assert _numbers(a) == _numbers(b)


# -- sweeps: worker processes and Ray ----------------------------------------------


def _children(pid: int) -> set[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.add(int(stat.parent.name))
    return kids


def _running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _gone(pids: set[int]) -> bool:
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        alive = [p for p in pids if _running(p)]
        if not alive:
            return True
        time.sleep(0.1)
    return False


SWEEP = ["sweep", "--param", "n_mt=6,8", "--seeds", "0-15", "--horizon", "40", "--methods",
         "kmeans,greedy"]  # fmt: skip


def _sweep_files_and_rerun(tmp_path: Path, extra: list[str]) -> None:
    jobs = next((tmp_path / "a" / "sweeps").iterdir()) / "jobs"
    kept = _check_cache(jobs, 1)
    assert len(kept) < 2 * 16 * 2  # it stopped before the end
    main([*SWEEP, *extra, "--quiet", "--out", str(tmp_path / "a")])
    main([*SWEEP, "--workers", "1", "--quiet", "--out", str(tmp_path / "b")])
    (a,) = [p for p in (tmp_path / "a").glob("*_sweep_*.csv") if "summary" not in p.name]
    (b,) = [p for p in (tmp_path / "b").glob("*_sweep_*.csv") if "summary" not in p.name]
    assert _numbers(a) == _numbers(b)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_sigint_during_a_local_sweep_stops_its_workers(tmp_path):
    run = Running([*SWEEP, "--workers", "2", "--out", str(tmp_path / "a")], tmp_path)
    ready = re.compile(r"seed \d+: return")
    deadline = time.monotonic() + START_S
    while not ready.search(run.out.decode(errors="replace")) and time.monotonic() < deadline:
        assert run.proc.poll() is None, run.stderr[-2000:]
        time.sleep(0.05)
    workers = _children(run.proc.pid)
    assert workers  # the pool's processes
    _interrupted(run.interrupt(), run)
    assert _gone(workers), "a worker process outlived the sweep"
    _sweep_files_and_rerun(tmp_path, ["--workers", "2"])


@pytest.mark.slow
def test_sigint_during_a_ray_sweep_cancels_and_shuts_down(tmp_path):
    pytest.importorskip("ray")
    run = Running([*SWEEP, "--backend", "ray", "--workers", "2", "--out", str(tmp_path / "a")],
                  tmp_path)  # fmt: skip
    ready = re.compile(r"seed \d+: return")
    deadline = time.monotonic() + START_S
    while not ready.search(run.out.decode(errors="replace")) and time.monotonic() < deadline:
        assert run.proc.poll() is None, run.stderr[-2000:]
        time.sleep(0.05)
    _interrupted(run.interrupt(), run)
    _sweep_files_and_rerun(tmp_path, ["--workers", "1"])


def test_a_ray_address_where_nothing_answers_is_one_line(tmp_path):
    pytest.importorskip("ray")
    proc = subprocess.run(
        [sys.executable, "-m", "uavopt.cli", "sweep", "--backend", "ray", "--address",
         "127.0.0.1:1", "--param", "n_mt=6", "--seeds", "0", "--horizon", "2", "--methods",
         "kmeans", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert "--address 127.0.0.1:1" in err[0] and "no Ray cluster answers" in err[0]


def test_a_closed_pipe_still_writes_the_sweeps_files(tmp_path):
    proc = subprocess.run(
        f"{sys.executable} -m uavopt.cli sweep --param n_mt=6,8 --seeds 0-1 --horizon 3 "
        f"--methods kmeans --workers 1 --out {tmp_path} | head -1",
        shell=True, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.stdout.startswith("sweep of") and len(proc.stdout.splitlines()) == 1
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr
    assert len(list(tmp_path.glob("*_summary.csv"))) == 1
    assert len(list(tmp_path.glob("*_n_mt.png"))) == 1


# -- train ---------------------------------------------------------------------------

TRAIN = ["train", "--algo", "maddpg", "--steps", "192", "--num-envs", "4", "--warmup", "8",
         "--batch-size", "8", "--eval-every", "64", "--eval-seeds", "0", "--eval-horizon", "2",
         "--checkpoint-every", "32"]  # fmt: skip


def test_sigint_during_train_keeps_a_valid_checkpoint_that_resumes(tmp_path, monkeypatch):
    import torch

    import rl.train

    run = Running([*TRAIN, "--out", str(tmp_path / "a")], tmp_path)
    folder = tmp_path / "a" / "maddpg_uavopt-v1+batch_size=8_calibrated-v1_seed0"
    run.wait_for(lambda text: (folder / "checkpoint.pt").exists())
    _interrupted(run.interrupt(), run)
    blob = torch.load(folder / "checkpoint.pt", weights_only=False)  # whole, loadable
    assert blob["format"] == "uavopt-rl-checkpoint-v1"
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp")]
    assert re.search(r"kept a checkpoint at \d+ transitions in \S+checkpoint\.pt", run.stderr)
    loaded = []
    real = rl.train.load_checkpoint
    monkeypatch.setattr(rl.train, "load_checkpoint", lambda *a: loaded.append(1) or real(*a))
    main([*TRAIN, "--quiet", "--out", str(tmp_path / "a")])  # resumes from it
    assert loaded == [1]
    main([*TRAIN, "--quiet", "--out", str(tmp_path / "b")])
    other = tmp_path / "b" / folder.name
    assert _numbers(folder / "eval.csv") == _numbers(other / "eval.csv")
    mine, theirs = (
        torch.load(f / "policy.pt", weights_only=True)["actor"] for f in (folder, other)
    )
    assert mine.keys() == theirs.keys()
    assert all(torch.equal(mine[k], theirs[k]) for k in mine)
