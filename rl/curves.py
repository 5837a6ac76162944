"""When a learning curve reaches its plateau: a rule fixed before looking at runs.

A curve is the rows of a run's ``eval.csv`` (one per evaluation, with ``env_steps``,
``wall_s`` and ``return``). Its *plateau level* is the mean return of its last
``last`` evaluations; its *start* the first evaluation's return. The curve reaches
its plateau at the first evaluation whose return has covered ``frac`` (default 90 %)
of the way from the start to the plateau level — the usual "time to 90 % of the
final performance" of RL benchmarks. ``stable`` says how many of the evaluations
after that point stay at or above that threshold, since a curve that touches it
once and falls back has not settled.

The level says nothing about how good the plateau is: compare it with the
heuristics' returns (``uavopt simulate``) for that.
"""

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Plateau", "finished_runs", "plateau", "plot_curves", "read_numbers", "run_curves"]


@dataclass(frozen=True)
class Plateau:
    """Where a curve reaches its plateau (see the module doc).

    Attributes:
        level: mean return of the last ``last`` evaluations.
        start: return of the first evaluation.
        threshold: start + frac · (level - start).
        env_steps: transitions at the first evaluation at or above the threshold.
        wall_s: wall-clock seconds of the run at that evaluation.
        stable: fraction of the later evaluations still at or above the threshold
            (1.0 when none follows).
        improved: whether the level is above the start at all; when not, the curve
            has no improvement to reach and ``env_steps``/``wall_s`` are those of the
            first evaluation.
    """

    level: float
    start: float
    threshold: float
    env_steps: int
    wall_s: float
    stable: float
    improved: bool


def plateau(rows: Sequence[dict[str, float]], frac: float = 0.9, last: int = 3) -> Plateau:
    """The plateau of one learning curve.

    Args:
        rows: evaluations in order, each with ``env_steps``, ``wall_s``, ``return``.
        frac: share of the improvement from start to level that counts as reached,
            in (0, 1].
        last: evaluations averaged for the level, >= 1 and fewer than ``len(rows)``.

    Raises:
        ValueError: too few rows for ``last``, or ``frac`` outside (0, 1].
    """
    if not 0 < frac <= 1:
        raise ValueError(f"frac must lie in (0, 1], got {frac}")
    if last < 1 or len(rows) <= last:
        raise ValueError(f"need more than last={last} evaluations, got {len(rows)}")
    ret = np.array([float(r["return"]) for r in rows])
    level = float(ret[-last:].mean())
    start = float(ret[0])
    threshold = start + frac * (level - start)
    improved = level > start
    i = int(np.argmax(ret >= threshold)) if improved else 0
    after = ret[i + 1 :]
    stable = float(np.mean(after >= threshold)) if len(after) else 1.0
    return Plateau(
        level=level,
        start=start,
        threshold=float(threshold),
        env_steps=int(rows[i]["env_steps"]),
        wall_s=float(rows[i]["wall_s"]),
        stable=stable,
        improved=bool(improved),
    )


def read_numbers(path: str | Path) -> list[dict[str, float]]:
    """A CSV's numeric columns as floats, one dict per row (text columns such as the
    scenario or the policy name are left out; empty cells are NaN)."""

    def num(v: str) -> float | None:
        try:
            return float(v) if v else float("nan")
        except ValueError:
            return None

    with open(path) as f:
        rows = [{k: num(v) for k, v in r.items()} for r in csv.DictReader(f)]
    return [{k: v for k, v in r.items() if v is not None} for r in rows]


def finished_runs(
    folder: str | Path, algo: str, preset: str, scenario: str = "calibrated-v1"
) -> list[Path]:
    """The finished run folders ``<algo>_<preset>_<scenario>_seed*`` in ``folder``
    (finished: trained, with a ``policy.pt``, or tested, with a ``test.csv``, as
    committed outputs are), in seed order."""
    runs = sorted(Path(folder).glob(f"{algo}_{preset}_{scenario}_seed*"))
    return [r for r in runs if (r / "policy.pt").exists() or (r / "test.csv").exists()]


def run_curves(
    folder: str | Path, algo: str, preset: str, scenario: str = "calibrated-v1"
) -> list[list[dict[str, float]]]:
    """The learning curves (``eval.csv`` rows) of :func:`finished_runs`, one list per
    training seed."""
    return [read_numbers(r / "eval.csv") for r in finished_runs(folder, algo, preset, scenario)]


def plot_curves(ax: Any, curves: dict[str, list[list[dict[str, float]]]]) -> None:
    """Evaluation return against transitions on the matplotlib axes ``ax``: per
    algorithm the mean over its seeds and the min-max band (curves cut to the
    shortest run's evaluations)."""
    for algo, rows in curves.items():
        n = min(len(r) for r in rows)
        x = [r["env_steps"] for r in rows[0][:n]]
        y = np.array([[r["return"] for r in run[:n]] for run in rows])
        (line,) = ax.plot(x, y.mean(0), label=f"{algo} ({len(rows)} seeds)")
        ax.fill_between(x, y.min(0), y.max(0), color=line.get_color(), alpha=0.15)
    ax.set(xlabel="transitions", ylabel="evaluation return (mean, min-max band)")
    ax.grid(alpha=0.3)
