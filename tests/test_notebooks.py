"""Every notebook source runs, on the tiny budget of UAVOPT_QUICK=1."""

import runpy
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.py"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_quick(path, monkeypatch, capsys):
    monkeypatch.setenv("UAVOPT_QUICK", "1")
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
    monkeypatch.setenv("UAVOPT_OUT", str(tmp_path))
    nb = jupytext.read(str(path))
    code = [c.source for c in nb.cells if c.cell_type == "code"]
    assert code and any(c.cell_type == "markdown" for c in nb.cells)
    scope = {"__name__": "__main__"}  # no __file__, as in a kernel
    for source in code:
        exec(compile(source, str(path), "exec"), scope)
    assert "cost" in capsys.readouterr().out
