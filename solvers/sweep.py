"""Sweeps over scenario parameters: every method on every point and seed, resumable.

A sweep varies one scenario parameter at a time around a base scenario (``n_mt`` over
6, 8, …, 14; then ``bw_uav`` over its values; …). Each job, one (point, method,
seed), is one episode of :func:`solvers.episodes.episode_summary`; its row is written
atomically to its own JSON file under the sweep's folder, named by a hash of
everything that determines it (the point's scenario, the method, the horizon, the
solver options), so that a killed sweep resumes where it stopped, finished jobs are
never recomputed, and two sweeps that differ in anything never write the same file.

Backends run the same job function: ``"local"`` (a pool of ``workers`` processes on
this machine; 1 runs in this process) and ``"ray"`` (tasks on a Ray cluster,
``address`` or a local instance started for the sweep; the ``sweep`` extra,
``pip install -e ".[sweep]"``). Rows are written by the calling process only.

Each local worker process runs with one BLAS/OpenMP thread (``OMP_NUM_THREADS``,
``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS`` = ``threads_per_worker``, unless set
already): ``workers`` processes each with as many threads as cores oversubscribe the
machine (Ray sets ``OMP_NUM_THREADS`` to a task's CPUs itself).

Learned policies are trained for one (N, M), or for every M up to a largest one
(trained on randomised scenarios, ``uavopt train --randomize``); a point outside what
a policy was trained for is skipped for it (the skip is reported, never silent). A
learned method may be a template with ``{param}`` and ``{value}`` (e.g.
``runs/han-matd3_uavopt-v5_calibrated-v1+n_mt={value}_seed0/best.pt``): each point
loads its own policy, one trained per point, and the rows carry the template as the
method. A job's file name includes the policy's fingerprint (a digest of its
weights), so a retrained policy file is run again, never read from an older result.
"""

import contextlib
import json
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import uavopt
from uavopt.clitools import run_name
from uavopt.io import atomic_write_text, read_json
from uavopt.rollout import ci95

from .episodes import OPTIONS_READ, SUMMARY_COLUMNS, episode_summary

__all__ = [
    "BACKENDS",
    "Job",
    "SweepSpec",
    "is_learned",
    "plot_sweep",
    "run_sweep",
    "source_of",
    "summarize_sweep",
    "sweep_jobs",
]

BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs.

    Attributes:
        base: the base scenario (every parameter not swept keeps its value).
        params: ``{name: values}``, each a :class:`uavopt.Scenario` field swept on
            its own around ``base`` (values as the field takes them).
        methods: heuristics and solvers of :data:`solvers.episodes.METHODS` and
            :data:`uavopt.policies.POLICIES`, or learned policies (shipped names or
            policy files).
        seeds: episode seeds of every point.
        horizon: slots per episode (``None``: each point's scenario horizon).
        options: the solvers' options (``nsga2``, ``planner``), as
            :func:`solvers.episodes.solve_episode` takes them.
    """

    base: uavopt.Scenario
    params: dict[str, tuple[Any, ...]]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    horizon: int | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def point(self, param: str, value: Any) -> uavopt.Scenario:
        """The scenario of one point (raises :class:`uavopt.ScenarioError` naming the
        field for a bad value)."""
        return self.base.replace(**{param: value})


@dataclass(frozen=True)
class Job:
    """One episode of a sweep: the point (``param`` = ``value``), method and seed."""

    param: str
    value: Any
    method: str
    seed: int
    scenario: uavopt.Scenario
    horizon: int
    key: str  # the seed and a hash of everything that determines the row
    source: str = ""  # what the episode loads (a template's policy at this point)

    @property
    def file(self) -> str:
        """The job's file, relative to the sweep's folder."""
        return f"jobs/{self.param}={self.value}/{self.method.replace('/', '_')}_{self.key}.json"


def is_learned(method: str) -> bool:
    """Whether ``method`` is a learned policy (or a template of one), not a
    heuristic or solver."""
    from .episodes import METHODS

    return method not in METHODS and method not in uavopt.policies.POLICIES


def source_of(method: str, param: str, value: Any) -> str:
    """The policy a (template) method loads at the point ``param`` = ``value``."""
    if "{" not in method:
        return method
    try:
        return method.format(param=param, value=value)
    except (KeyError, IndexError, ValueError):
        raise ValueError(
            f"method {method!r}: a template takes {{param}} and {{value}} only"
        ) from None


def _options_of(spec: SweepSpec, method: str) -> dict[str, str]:
    """The options of ``spec`` that ``method``'s rows depend on, as their reprs (in a
    job's key: a change of the planner's options reruns MPC, not the heuristics)."""
    keys = OPTIONS_READ.get(method, ())
    return {k: repr(v) for k, v in sorted(spec.options.items()) if k in keys}


def sweep_jobs(spec: SweepSpec) -> tuple[list[Job], list[str]]:
    """Every job of ``spec`` and the notes on what was skipped (learned policies at
    points whose N or M they were not trained for, or whose template names no
    policy there)."""
    loaded: dict[str, Any] = {}
    found: dict[str, int] = {m: 0 for m in spec.methods if "{" in m}  # points with a file
    jobs, notes = [], []
    for param, values in spec.params.items():
        for value in values:
            sc = spec.point(param, value)
            horizon = sc.horizon if spec.horizon is None else int(spec.horizon)
            for method in spec.methods:
                source, tag = method, None
                if is_learned(method):
                    source = source_of(method, param, value)
                    if source not in loaded:
                        try:  # an unreadable file is an error (ValueError), not a skip
                            loaded[source] = uavopt.policies.load_learned_policy(source)
                        except FileNotFoundError as exc:
                            if source == method:  # a plain name or file must exist
                                raise
                            notes.append(f"{method} skipped at {param}={value}: {exc}")
                            continue
                    if method in found:
                        found[method] += 1
                    try:
                        loaded[source].check(sc)  # trained for other N or M: skipped
                    except ValueError as exc:
                        notes.append(f"{method} skipped at {param}={value}: {exc}")
                        continue
                    tag = getattr(loaded[source], "fingerprint", lambda: None)()
                for seed in map(int, spec.seeds):
                    parts = (sc.to_dict(), method, seed, horizon, _options_of(spec, method))
                    if tag is not None:  # the weights too: a retrained file is rerun
                        parts = (*parts, source, tag)
                    key = run_name(f"seed{seed}", *parts)
                    jobs.append(Job(param, value, method, seed, sc, horizon, key, source))
    missing = [m for m, count in found.items() if count == 0]
    if missing:
        raise FileNotFoundError(
            f"the template {missing[0]!r} names no policy file at any point (its {{value}} "
            "is each value as read, e.g. 10000000.0 for 1e7, as uavopt train --set names "
            "its run folders)"
        )
    return jobs, notes


#: the thread-count variables :func:`worker_threads` sets for the worker processes
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def worker_threads(threads: int | None) -> Iterator[None]:
    """While open, :data:`THREAD_VARS` say ``threads`` where they are unset, so that
    processes spawned meanwhile start with that many BLAS/OpenMP threads (the
    variables are read when numpy and torch load); restored on exit. ``None``
    changes nothing."""
    if threads is None:
        yield
        return
    if threads < 1:
        raise ValueError(f"threads_per_worker must be >= 1 or None, got {threads}")
    added = [k for k in THREAD_VARS if k not in os.environ]
    os.environ.update({k: str(threads) for k in added})
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _run_job(sc: uavopt.Scenario, method: str, seed: int, horizon: int, options: dict) -> dict:
    """The job function every backend runs (module level: picklable)."""
    return episode_summary(sc, method, seed, horizon, options)


def _write(out: Path, job: Job, row: dict[str, Any]) -> dict[str, Any]:
    row = {"param": job.param, "value": job.value, **row, "method": job.method,
           "scenario": job.scenario.name}  # fmt: skip
    if job.source and job.source != job.method:
        row["source"] = job.source
    path = out / job.file
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(row, sort_keys=True))
    return row


def _episode_row(row: dict[str, Any]) -> dict[str, Any]:
    """A job file's row without its point (``param``, ``value``) and what
    :func:`_write` sets again: the episode's own numbers, to write under a twin job."""
    return {k: v for k, v in row.items() if k not in ("param", "value", "source")}


def run_sweep(
    spec: SweepSpec,
    out: Path,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    progress: Callable[[Job, dict[str, Any]], None] | None = None,
    threads_per_worker: int | None = 1,
) -> tuple[list[dict[str, Any]], list[str]]:
    """Run every job of ``spec`` not finished yet under ``out``; returns every job's
    row (finished before or now, in job order) and the skip notes.

    Args:
        out: the sweep's folder (created); each finished job has its file there.
        backend: ``"local"`` or ``"ray"`` (:data:`BACKENDS`).
        workers: local processes (1: in this process), or the CPUs of the local
            Ray instance started when ``address`` is None.
        address: a running Ray cluster's address (``ray.init(address=...)``).
        progress: called in this process after each job that ran now.
        threads_per_worker: BLAS/OpenMP threads of each local worker process
            (:func:`worker_threads`; where the variables are unset); ``None`` leaves
            them to the libraries (as many as cores, each).

    Raises:
        ValueError: an unknown backend or workers < 1; ImportError (with the pip
            command) for ``"ray"`` without Ray.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out = Path(out)
    jobs, notes = sweep_jobs(spec)
    done = {j.file: read_json(out / j.file) for j in jobs if (out / j.file).exists()}
    # Jobs with one key are one episode (the same scenario, method, seed, horizon,
    # options and weights; e.g. the base scenario, a point of every parameter's
    # sweep): run once, its row written under each job's own point.
    ran = {j.key: done[j.file] for j in jobs if j.file in done}
    for j in jobs:
        if j.file not in done and j.key in ran:
            done[j.file] = _write(out, j, _episode_row(ran[j.key]))
    todo: list[Job] = []
    twins: dict[str, list[Job]] = {}
    for j in jobs:
        if j.file not in done:
            if j.key in twins:
                twins[j.key].append(j)
            else:
                twins[j.key] = []
                todo.append(j)

    def finish(job: Job, row: dict[str, Any]) -> None:
        done[job.file] = _write(out, job, row)
        for twin in twins[job.key]:
            done[twin.file] = _write(out, twin, row)
        if progress is not None:
            progress(job, done[job.file])

    args = [(j.scenario, j.source or j.method, j.seed, j.horizon, spec.options) for j in todo]
    if backend == "ray":
        _run_ray(todo, args, finish, workers, address)
    elif workers == 1 or len(todo) <= 1:
        for job, a in zip(todo, args, strict=True):
            finish(job, _run_job(*a))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # spawn: the workers start clean (no forked torch or thread-pool state), and
        # are spawned at submit, while the thread variables say threads_per_worker
        ctx = mp.get_context("spawn")
        with worker_threads(threads_per_worker), ProcessPoolExecutor(workers, ctx) as pool:
            futures = {pool.submit(_run_job, *a): job for job, a in zip(todo, args, strict=True)}
            for fut in as_completed(futures):
                finish(futures[fut], fut.result())
    return [done[j.file] for j in jobs], notes


def _run_ray(todo: list[Job], args: list[tuple], finish: Callable, workers: int,
             address: str | None) -> None:  # fmt: skip
    try:
        import ray
    except ImportError:
        raise ImportError(
            "--backend ray needs Ray: pip install -e '.[sweep]' (or pip install ray)"
        ) from None
    started = not ray.is_initialized()
    if started:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(_run_job)
        pending = {remote.remote(*a): job for job, a in zip(todo, args, strict=True)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                finish(pending.pop(ref), ray.get(ref))
    finally:
        if started:
            ray.shutdown()


def summarize_sweep(
    rows: Iterable[dict[str, Any]], extra: tuple[str, ...] = ()
) -> list[dict[str, Any]]:
    """Mean and 95 % confidence half-width (Student t over seeds) of every
    :data:`~solvers.episodes.SUMMARY_COLUMNS` entry, the wall time and the ``extra``
    columns the caller added to each row (these also with their ``_min`` and ``_max``
    over the seeds), per (param, value, method), in the order first seen."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["param"], r["value"], r["method"]), []).append(r)
    out = []
    for (param, value, method), mine in groups.items():
        entry: dict[str, Any] = {"param": param, "value": value, "method": method,
                                 "seeds": len(mine)}  # fmt: skip
        for col in (*SUMMARY_COLUMNS, "time", *extra):
            vals = np.array([r[col] for r in mine], float)
            entry[col] = float(vals.mean())
            entry[f"{col}_ci95"] = ci95(vals)
            if col in extra:
                entry[f"{col}_min"], entry[f"{col}_max"] = float(vals.min()), float(vals.max())
        out.append(entry)
    return out


def plot_sweep(
    path: str | Path,
    param: str,
    summary: list[dict[str, Any]],
    title: str,
    panels: tuple[str, ...],
    bounds: dict[Any, float] | None = None,
) -> None:
    """One figure of a swept parameter: a panel per summary column of ``panels``,
    each method's mean ± 95 % CI against the value (the entries of
    :func:`summarize_sweep` with this ``param``); ``bounds`` (value -> Σ C(t) lower
    bound) is drawn as a dashed line in the ``"cost"`` panel. A ``"gap"`` panel (the
    per-episode gap to the certified bound in %, positive) has a log axis, so that a
    gap of 2 % and one of 400 % can be read off the same panel, and its bars are the
    seeds' min-max (a symmetric interval would reach below 0 where the seeds spread)
    when the summary has them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mine = [e for e in summary if e["param"] == param]
    methods = list(dict.fromkeys(e["method"] for e in mine))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.3 * len(panels), 3.1))
    for ax, col in zip(axes, panels, strict=True):
        for i, method in enumerate(methods):
            rows = [e for e in mine if e["method"] == method]
            y = np.array([e[col] for e in rows])
            if col == "gap" and all(f"{col}_min" in e for e in rows):
                err = [y - [e[f"{col}_min"] for e in rows], [e[f"{col}_max"] for e in rows] - y]
            else:
                err = [e[f"{col}_ci95"] for e in rows]
            ax.errorbar([e["value"] for e in rows], y, yerr=err, marker="o", ms=3, capsize=2,
                        label=method, color=f"C{i}")  # fmt: skip
        if col == "cost" and bounds is not None:
            xs = sorted({e["value"] for e in mine})
            ax.plot(xs, [bounds[x] for x in xs], "k--", lw=1.2,
                    label="horizon lower bound (certified)")  # fmt: skip
        titles = {"cost": "Σ C(t) (lower is better)",
                  "gap": "gap to the certified bound [%]\n(mean, seeds' min-max)"}  # fmt: skip
        ax.set_title(titles.get(col, f"{col} (episode mean)"), fontsize=9)
        if col == "gap":
            ax.set_yscale("log")
        ax.set_xlabel(param)
        ax.grid(alpha=0.3)
    axes[panels.index("cost") if "cost" in panels else -1].legend(fontsize=6)  # the bound's
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
