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
