"""Every notebook source runs, on the tiny budget of UAVOPT_QUICK=1, and writes its
figures to $UAVOPT_NOTEBOOK_OUT (or the system's temporary folder), never into the
repository."""

import runpy
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.py"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_quick(path, monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("UAVOPT_QUICK", "1")
    monkeypatch.setenv("UAVOPT_NOTEBOOK_OUT", str(tmp_path))
    runpy.run_path(str(path), run_name="__main__")
    assert "cost" in capsys.readouterr().out


def test_there_are_notebooks():
    assert NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_as_jupyter_runs_it(path, monkeypatch, capsys, tmp_path):
    """Jupyter executes the cells without ``__file__`` (a NameError before); with
    jupytext (the dev extra) the source reads as a notebook of cells."""
    jupytext = pytest.importorskip("jupytext")
    monkeypatch.setenv("UAVOPT_QUICK", "1")
    monkeypatch.setenv("UAVOPT_NOTEBOOK_OUT", str(tmp_path))
    nb = jupytext.read(str(path))
    code = [c.source for c in nb.cells if c.cell_type == "code"]
    assert code and any(c.cell_type == "markdown" for c in nb.cells)
    scope = {"__name__": "__main__"}  # no __file__, as in a kernel
    for source in code:
        exec(compile(source, str(path), "exec"), scope)
    assert "cost" in capsys.readouterr().out


IPYNB = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_every_notebook_source_has_its_paired_ipynb_in_sync():
    """Each ``.py`` source has its ``.ipynb`` beside it with the same cells (jupytext
    pairing; ``jupytext --sync notebooks/*.ipynb`` after editing either)."""
    jupytext = pytest.importorskip("jupytext")
    assert [p.stem for p in IPYNB] == [p.stem for p in NOTEBOOKS]
    for py, nb in zip(NOTEBOOKS, IPYNB, strict=True):
        a, b = jupytext.read(str(py)), jupytext.read(str(nb))
        assert [(c.cell_type, c.source) for c in a.cells] == [
            (c.cell_type, c.source) for c in b.cells
        ], py.name


@pytest.mark.parametrize("path", IPYNB, ids=lambda p: p.name)
def test_ipynb_executes_in_a_kernel(path, monkeypatch, tmp_path):
    """The notebook as Jupyter runs it: every cell in a fresh IPython kernel (nbclient),
    on the quick budget, writing nothing into the repository; a cell that raises
    fails the test."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    monkeypatch.setenv("UAVOPT_QUICK", "1")
    # as a user runs it from notebooks/, without UAVOPT_NOTEBOOK_OUT: the figures go to
    # the system's temporary folder (here tmp_path, through TMPDIR)
    monkeypatch.delenv("UAVOPT_NOTEBOOK_OUT", raising=False)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    nb = nbformat.read(str(path), as_version=4)
    before = sorted(path.parent.iterdir())
    where = {"metadata": {"path": str(path.parent)}}  # the kernel's working folder
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources=where)
    client.execute()
    text = "".join(
        o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )
    assert "cost" in text
    assert sorted(path.parent.iterdir()) == before, "the notebook wrote into notebooks/"
    if "savefig" in path.with_suffix(".py").read_text():
        assert list((tmp_path / "uavopt-nb").glob("*.png")), "no figure in the temporary folder"


def test_a_script_run_from_notebooks_writes_into_the_temporary_folder(monkeypatch, tmp_path):
    """Run as a script from inside notebooks/ with no UAVOPT_NOTEBOOK_OUT: the figure
    goes to the system's temporary folder, nothing into notebooks/."""
    path = NOTEBOOKS[0]
    monkeypatch.setenv("UAVOPT_QUICK", "1")
    monkeypatch.delenv("UAVOPT_NOTEBOOK_OUT", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.chdir(path.parent)
    before = sorted(path.parent.iterdir())
    runpy.run_path(str(path), run_name="__main__")
    assert sorted(path.parent.iterdir()) == before, "the notebook wrote into notebooks/"
    assert list((tmp_path / "uavopt-nb").glob("*.png"))


def test_jupyter_nbconvert_executes_a_notebook(monkeypatch, tmp_path):
    """``jupyter nbconvert --execute`` (the dev extra installs it) runs a notebook as a
    user would, its executed copy and figures outside the repository."""
    pytest.importorskip("nbconvert")
    jupyter = shutil.which("jupyter") or pytest.skip("no jupyter command")
    path = min(IPYNB, key=lambda p: p.stat().st_size)
    monkeypatch.setenv("UAVOPT_QUICK", "1")
    monkeypatch.setenv("UAVOPT_NOTEBOOK_OUT", str(tmp_path / "figures"))
    done = subprocess.run(
        [jupyter, "nbconvert", "--to", "notebook", "--execute", "--output-dir", str(tmp_path),
         str(path)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / path.name).exists()
