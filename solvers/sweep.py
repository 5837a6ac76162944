"""Sweeps over scenario parameters: every method on every point and seed, resumable.

A sweep varies one scenario parameter at a time around a base scenario (``n_mt`` over
6, 8, …, 14; then ``bw_uav`` over its values; …). Each job, one (point, method,
seed), is one episode of :func:`solvers.episodes.episode_summary`; its row is written
atomically to its own JSON file under the sweep's folder, named by its cache key
(:func:`solvers.episodes.episode_key`, :func:`uavopt.cache.result_key`: the point's
scenario, the method, the seed, the horizon, the solver options the method reads, a
policy file's bytes and the code), so that a killed sweep resumes where it stopped,
finished jobs are never recomputed, and two sweeps that differ in anything never
write the same file. A job file that cannot be read back (empty, truncated, another
type, a field missing) is named in one line, moved aside and run again; a job whose
solve failed is reported in its row but not written (docs/cache.md).

Backends run the same job function: ``"local"`` (a pool of ``workers`` processes on
this machine; 1 runs in this process) and ``"ray"`` (tasks on a Ray cluster,
``address`` or a local instance started for the sweep; the ``sweep`` extra,
``pip install -e ".[sweep]"``). Rows are written by the calling process only. Ctrl-C
(:class:`KeyboardInterrupt` in the calling process) stops every backend: the local
workers (which ignore SIGINT themselves) are terminated, Ray tasks cancelled and a
local Ray instance shut down; the finished jobs' files stay, and no partial one is
written.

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
method. A job's file name includes the SHA-256 of the policy file's bytes, so a
retrained policy file is run again, never read from an older result.
"""

import contextlib
import os
import signal
import socket
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import uavopt
from uavopt.cache import CACHED, INTERRUPTED, check_row, load_record, store_record
from uavopt.io import check_interrupt, note_saved, save_figure

from .episodes import SUMMARY_COLUMNS, episode_key, episode_summary, summarize_episodes
from .episodes import is_learned as is_learned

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
    key: str  # the seed and the row's cache key (solvers.episodes.episode_key)
    source: str = ""  # what the episode loads (a template's policy at this point)

    @property
    def file(self) -> str:
        """The job's file, relative to the sweep's folder."""
        return f"jobs/{self.param}={self.value}/{self.method.replace('/', '_')}_{self.key}.json"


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
                source = method
                if is_learned(method):
                    source = source_of(method, param, value)
                    if source not in loaded:
                        try:  # an unreadable file is an error (ValueError), not a skip
                            loaded[source] = uavopt.policies.resolve_policy(source)
                        except FileNotFoundError as exc:
                            if source == method:  # a plain name or file must exist
                                raise
                            notes.append(f"{method} skipped at {param}={value}: {exc}")
                            continue
                    if method in found:
                        found[method] += 1
                    try:  # trained for other N or M: skipped
                        getattr(loaded[source], "check", lambda _sc: None)(sc)
                    except ValueError as exc:
                        notes.append(f"{method} skipped at {param}={value}: {exc}")
                        continue
                for seed in map(int, spec.seeds):
                    # a learned policy's file bytes too: a retrained file is rerun
                    key = episode_key(sc, method, horizon, spec.options, seed, source)
                    jobs.append(Job(param, value, method, seed, sc, horizon,
                                    f"seed{seed}_{key}", source))  # fmt: skip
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


def _run_job(
    sc: uavopt.Scenario,
    method: str,
    seed: int,
    horizon: int,
    options: dict,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """The job function every backend runs (module level: picklable); ``progress``
    is called after each slot."""
    return episode_summary(sc, method, seed, horizon, options, progress)


def _between_slots(_k: int) -> None:
    """In-process jobs: a Ctrl-C that a solver caught stops the sweep at the next
    slot (:func:`uavopt.io.check_interrupt`)."""
    check_interrupt()


def _worker_job(index: int, args: tuple) -> tuple[int, dict]:
    """A job in a worker process (local pool or Ray): ``(index, row)``. A
    :class:`KeyboardInterrupt` there (a SIGINT that IPOPT caught) comes back as an
    ``interrupted`` row, which stops the sweep, instead of killing the worker."""
    try:
        return index, _run_job(*args)
    except KeyboardInterrupt:
        return index, {"status": INTERRUPTED}


def _ignore_sigint() -> None:
    """A local worker's initializer: Ctrl-C is the calling process's to handle."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _write(out: Path, job: Job, row: dict[str, Any]) -> dict[str, Any]:
    """The job's row (its point, method and scenario added), written to its file
    when the episode finished (:data:`uavopt.cache.CACHED`); a failed one is only
    returned; an interrupted one raises :class:`KeyboardInterrupt`."""
    if row.get("status") == INTERRUPTED:
        raise KeyboardInterrupt
    row = {"param": job.param, "value": job.value, **row, "method": job.method,
           "scenario": job.scenario.name}  # fmt: skip
    if job.source and job.source != job.method:
        row["source"] = job.source
    if row.get("status") in CACHED:
        store_record(out / job.file, row, sort_keys=True)
    else:
        sys.stderr.write(f"uavopt: {job.param}={job.value} {job.method} seed {job.seed} "
                         f"ended {row.get('status')!r}: reported in its row, not stored "
                         "(it runs again next time)\n")  # fmt: skip
    return row


def _read(out: Path, job: Job) -> dict[str, Any] | None:
    """The job's stored row, or None: none, or unreadable (named, moved aside)."""

    def check(row: Any) -> None:
        check_row(row, (*SUMMARY_COLUMNS, "time"), ("method",), seed=job.seed)
        if row["method"] != job.method:
            raise ValueError(f"method {row['method']!r}, expected {job.method!r}")

    return load_record(out / job.file, check)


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
    done = {j.file: row for j in jobs if (row := _read(out, j)) is not None}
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
        kept = sum(r.get("status") in CACHED for r in done.values())
        note_saved("jobs", out / "jobs", f"{kept} of {len(jobs)} episodes")
        if progress is not None:
            progress(job, done[job.file])

    args = [(j.scenario, j.source or j.method, j.seed, j.horizon, spec.options) for j in todo]
    if backend == "ray":
        _run_ray(todo, args, finish, workers, address)
    elif workers == 1 or len(todo) <= 1:
        for job, a in zip(todo, args, strict=True):
            finish(job, _run_job(*a, _between_slots))
    else:
        with worker_threads(threads_per_worker):
            _run_local(todo, args, finish, workers)
    return [done[j.file] for j in jobs], notes


def _run_local(todo: list[Job], args: list[tuple], finish: Callable, workers: int) -> None:
    """The jobs on a pool of ``workers`` spawned processes, each row finished in this
    process as it arrives; on Ctrl-C (or any error) the workers are terminated."""
    import multiprocessing as mp

    # spawn: the workers start clean (no forked torch or thread-pool state), while
    # the thread variables say threads_per_worker; they start with SIGINT ignored
    # (inherited through exec, and again by the initializer), so that a Ctrl-C at
    # the terminal reaches this process only, which terminates them
    main = threading.current_thread() is threading.main_thread()  # (signals: main only)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        pool = mp.get_context("spawn").Pool(min(workers, len(todo)), _ignore_sigint)
    finally:
        if main:
            signal.signal(signal.SIGINT, signal.default_int_handler if previous is None
                          else previous)  # fmt: skip
    try:
        for index, row in pool.imap_unordered(_star_job, list(enumerate(args))):
            finish(todo[index], row)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def _star_job(item: tuple[int, tuple]) -> tuple[int, dict]:
    return _worker_job(*item)


def check_ray_address(address: str, timeout: float = 3.0) -> None:
    """Raise :class:`ConnectionError` (one line) unless something answers at the Ray
    cluster ``address`` (``host:port`` or ``ray://host:port``) within ``timeout``
    seconds: ``ray.init`` would otherwise retry for minutes. ``auto`` and ``local``
    are left to Ray."""
    if address in ("auto", "local"):
        return
    where = address.removeprefix("ray://")
    host, sep, port = where.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ConnectionError(f"--address {address}: expected HOST:PORT or ray://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as exc:
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise ConnectionError(
            f"--address {address}: no Ray cluster answers there ({reason})"
        ) from None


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
            check_ray_address(address)  # one line at once, not minutes of retries
            ray.init(address=address, log_to_driver=False)
    pending: dict[Any, int] = {}
    try:
        remote = ray.remote(_worker_job)
        pending = {remote.remote(i, a): i for i, a in enumerate(args)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                pending.pop(ref)
                index, row = ray.get(ref)
                finish(todo[index], row)
    except BaseException:
        # Ctrl-C or an error: stop what still runs. A local instance started here is
        # shut down below with its workers; on a cluster the tasks are cancelled
        # (not forced: a forced cancel racing a task's completion can abort Ray)
        if not started or address is not None:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=False)
        raise
    finally:
        if started:
            ray.shutdown()


def summarize_sweep(
    rows: Iterable[dict[str, Any]], extra: tuple[str, ...] = ()
) -> list[dict[str, Any]]:
    """Mean and 95 % confidence half-width (Student t over seeds) of every
    :data:`~solvers.episodes.SUMMARY_COLUMNS` entry, the wall time and the ``extra``
    columns the caller added to each row (these also with their ``_min`` and ``_max``
    over the seeds), per (param, value, method), in the order first seen; ``status``
    lists the statuses of the seeds' episodes (``;``-joined):
    :func:`solvers.episodes.summarize_episodes` grouped by the sweep's point."""
    return summarize_episodes(
        rows, by=("param", "value", "method"), columns=(*SUMMARY_COLUMNS, "time"), ranges=extra
    )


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
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)
