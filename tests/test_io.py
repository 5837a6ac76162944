"""Atomic writes: the umask's file mode, nothing left behind on failure, figures
included, and a failed write named in one line (exit 2)."""

import os
import stat

import pytest

from uavopt.io import atomic_path, atomic_write_text, write_csv


@pytest.mark.parametrize("mask,mode", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600)])
def test_atomic_writes_get_the_umask_mode(tmp_path, mask, mode):
    """mkstemp's temporary files are 0600; the result must have the mode
    of a file created under the umask, as the PNGs do."""
    old = os.umask(mask)
    try:
        atomic_write_text(tmp_path / "a.json", "{}")
        write_csv(tmp_path / "b.csv", [{"x": 1}])
        with atomic_path(tmp_path / "c.pt") as tmp:
            with open(tmp, "wb") as f:
                f.write(b"\0")
        with open(tmp_path / "d.png", "w") as f:  # what a plain open gives
            f.write("x")
    finally:
        os.umask(old)
    for name in ("a.json", "b.csv", "c.pt", "d.png"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode, name


def test_atomic_path_leaves_the_old_file_and_no_temporary_on_error(tmp_path):
    target = tmp_path / "r.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            with open(tmp, "w") as f:
                f.write("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv"]


def test_a_figure_is_written_atomically_and_a_failed_one_leaves_nothing(tmp_path):
    """A savefig that fails half-way (a full disk) leaves the previous figure or
    none, never a truncated one, and no temporary file."""
    import errno

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uavopt.io import WriteError, save_figure

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    png = tmp_path / "f.png"
    save_figure(fig, png, dpi=50)
    good = png.read_bytes()
    assert good.startswith(b"\x89PNG") and stat.S_IMODE(png.stat().st_mode) != 0o600

    def full_disk(target, **kw):
        with open(target, "wb") as f:
            f.write(b"\x89PNG half")
        raise OSError(errno.ENOSPC, "No space left on device")

    fig.savefig = full_disk
    with pytest.raises(WriteError) as exc:
        save_figure(fig, png)
    assert exc.value.path == png and exc.value.errno == errno.ENOSPC
    assert str(exc.value) == f"cannot write {png}: No space left on device"
    assert png.read_bytes() == good and sorted(p.name for p in tmp_path.iterdir()) == ["f.png"]
    with pytest.raises(WriteError):
        save_figure(fig, tmp_path / "new.png")
    assert not (tmp_path / "new.png").exists()
    plt.close(fig)


def test_a_full_disk_is_one_line_naming_the_file_and_exit_2(tmp_path, monkeypatch, capsys):
    import errno

    from matplotlib.figure import Figure

    from uavopt.cli import main

    def full_disk(self, target, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", full_disk)
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--policy", "kmeans", "--seeds", "0", "--horizon", "2", "--plot",
              "--quiet", "--out", str(tmp_path)])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "Traceback" not in err[0]
    assert not list(tmp_path.glob("*_paths.png"))  # no empty or truncated figure
    assert err[0].startswith("uavopt: error: cannot write ") and "_paths.png" in err[0]
    assert err[0].endswith("No space left on device")
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="resource limits are POSIX")
def test_a_file_size_limit_in_a_real_process_is_one_line_and_exit_2(tmp_path):
    """A real write failure (RLIMIT_FSIZE: the kernel refuses the write, as on a full
    disk): the figure is not written, the command says which file and exits 2."""
    import resource
    import signal
    import subprocess
    import sys

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of a kill
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    proc = subprocess.run(
        [sys.executable, "-m", "uavopt.cli", "simulate", "--policy", "kmeans", "--seeds", "0",
         "--horizon", "2", "--plot", "--quiet", "--out", str(tmp_path)],
        capture_output=True, text=True, preexec_fn=limit, timeout=120,
    )  # fmt: skip
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert "cannot write" in err[0] and "_paths.png" in err[0]
    assert not list(tmp_path.glob("*.png")) and not list(tmp_path.glob(".*.tmp"))
    assert list(tmp_path.glob("*_scenario.toml"))  # the small files before it are whole


def test_file_names_stay_under_the_file_systems_limit():
    from uavopt.clitools import NAME_LIMIT, bounded_name, run_name

    short = "calibrated-v1_kmeans-high"
    assert bounded_name(short) == short  # names that fit are kept as they are
    long_a, long_b = "x" * 300 + "_a", "x" * 300 + "_b"
    a, b = bounded_name(long_a), bounded_name(long_b)
    assert len(a.encode()) <= NAME_LIMIT and a != b  # still unique
    assert a.startswith("x" * 100) and bounded_name(long_a) == a  # deterministic
    assert len(run_name("é" * 200, {"seed": 0}).encode()) <= NAME_LIMIT  # bytes, not chars


def test_a_policy_with_a_long_run_name_evaluates(tmp_path, capsys):
    """A run folder named by many settings: its episode cache and table names fit."""
    import shutil

    from rl.policy import policy_path
    from uavopt.cli import main

    src = policy_path("han-matd3-calibrated-v2")
    run = tmp_path / ("matd3_scale-scratch-v1+" + "+".join(f"k{i}=1" for i in range(40)))
    run.mkdir()
    shutil.copy(src, run / "best.pt")
    main(["evaluate", "--scenario", "calibrated-v1", "--policy", str(run / "best.pt"),
          "--seeds", "0", "--horizon", "2", "--out", str(tmp_path / "out"), "--quiet"])  # fmt: skip
    assert "wrote" in capsys.readouterr().out
