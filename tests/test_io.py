"""Atomic writes: the umask's file mode, nothing left behind on failure."""

import os
import stat

import pytest

from uavopt.io import atomic_path, atomic_write_text, write_csv


@pytest.mark.parametrize("mask,mode", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600)])
def test_atomic_writes_get_the_umask_mode(tmp_path, mask, mode):
    """Issue 15 §5: mkstemp's temporary files are 0600; the result must have the mode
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
