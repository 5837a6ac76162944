"""Helpers for ``uavopt`` subcommands, the plugins' (``solvers``, ``rl``) included.

A subcommand reads its scenario (:func:`scenario_from_args`) and episodes
(:func:`episodes_from_args`), checks its output paths (:func:`output_dir`,
:func:`output_file`), keeps finished episodes across interruptions
(:func:`cached_episodes`), names its files after what made them (:func:`run_name`),
reports (:func:`report_episodes`, :func:`plot_paths`) and fails in one line
(:func:`fail`). Numeric flags take their ``type`` here (:func:`positive_number`,
:func:`nonnegative_number`, :func:`positive_int`, :func:`nonnegative_int`), lists
are checked for repeats (:func:`distinct`), so that every command refuses ``nan``,
``inf``, a zero limit or a repeated name alike. ``uavopt.cli`` holds the command
itself.
"""

import argparse
import hashlib
import json
import math
import sys
import tempfile
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from .cache import cached_episodes  # re-exported: the subcommands' episode cache
from .io import (
    format_table,
    parse_seeds,
    save_figure,
    write_csv,
)
from .rollout import SUMMARY_COLUMNS
from .scenario import DEFAULT_SCENARIO, PRESETS, Scenario, ScenarioError, load_scenario

__all__ = [
    "SCREEN_COLUMNS",
    "bounded_name",
    "cached_episodes",
    "distinct",
    "episodes_dir",
    "episodes_from_args",
    "fail",
    "nonnegative_int",
    "nonnegative_number",
    "output_dir",
    "output_file",
    "parse_value",
    "plot_paths",
    "positive_int",
    "positive_number",
    "report_episodes",
    "run_name",
    "scenario_flags",
    "scenario_from_args",
]

#: The columns of the per-episode table on screen.
SCREEN_COLUMNS = ["seed", *(c for c in SUMMARY_COLUMNS if c != "cost")]


def fail(message: str) -> NoReturn:
    """Exit with status 2 and a one-line error (for plugin subcommands too)."""
    sys.stderr.write(f"uavopt: error: {message}\n")
    raise SystemExit(2)


def _number_type(kind: type, strict: bool) -> Callable[[str], Any]:
    """An argparse ``type``: ``kind`` (int or float), finite, > 0 (``strict``) or
    >= 0; argparse then answers ``argument --flag: must be ...`` in one line."""
    what = {
        (float, True): "a finite number > 0",
        (float, False): "a finite number >= 0",
        (int, True): "an integer >= 1",
        (int, False): "an integer >= 0",
    }[kind, strict]

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        finite = kind is int or math.isfinite(value)
        if not finite or value < 0 or (strict and value == 0):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    parse.__name__ = f"{'positive' if strict else 'nonnegative'}_{kind.__name__}"
    return parse


#: argparse ``type`` of a time limit or tolerance that must be finite and > 0 [s].
positive_number = _number_type(float, strict=True)
#: argparse ``type`` of a finite number >= 0 (a relative gap: 0 asks for proof).
nonnegative_number = _number_type(float, strict=False)
#: argparse ``type`` of a count that must be >= 1 (iterations, nodes, slots).
positive_int = _number_type(int, strict=True)
#: argparse ``type`` of a count that may be 0 (0 documented as "the default").
nonnegative_int = _number_type(int, strict=False)


def distinct(items: Sequence[Any], flag: str) -> None:
    """Exit in one line (status 2) when ``items`` (a flag's comma list) is empty or
    names one item twice: a repeated method or value would be one run counted as
    two, with a spread of 0."""
    if not items:
        fail(f"{flag} names nothing")
    twice = [x for i, x in enumerate(items) if x in items[:i]]
    if twice:
        fail(f"{flag}: {twice[0]} appears twice; give each once")


def output_dir(path: str | Path, flag: str = "--out") -> Path:
    """The output folder ``path``, created, or a one-line error (exit 2) before any
    work when it cannot hold results: an empty name, a file on the way, no
    permission."""
    if not str(path).strip():  # Path("") is the current folder: never meant
        fail(f"{flag} is empty; give a folder (e.g. {flag} results)")
    p = Path(path)
    for part in (p, *p.parents):
        if part.exists() and not part.is_dir():
            fail(f"{flag} {path}: {part} is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"{flag} {path}: cannot create the folder ({exc.strerror or exc})")
    try:  # a probe file: permissions, read-only mounts, /proc and the like
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as exc:
        fail(f"{flag} {path}: cannot write in the folder ({exc.strerror or exc})")
    return p


def output_file(path: str | Path, flag: str) -> Path:
    """A file to be written at the end (``--json``): its folder checked by
    :func:`output_dir` now, so that no work is lost to a bad path."""
    if not str(path).strip():
        fail(f"{flag} is empty; give a file")
    p = Path(path)
    if p.is_dir():
        fail(f"{flag} {path}: a folder, not a file")
    output_dir(p.parent, flag)
    return p


def parse_value(raw: str) -> Any:
    """A parameter value typed on the command line, read as TOML (``14``, ``5e6``,
    ``true``); a bare word such as ``db`` or ``coverage`` stays a string."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _parse_set(items: list[str]) -> dict[str, Any]:
    """``["n_mt=14", "eta_unit=db"]`` -> overrides (:func:`parse_value`)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            fail(f"--set takes KEY=VALUE, got {item!r}")
        if key.strip() in out:
            fail(f"--set {key.strip()} is given twice; give each parameter once")
        out[key.strip()] = parse_value(raw)
    return out


def scenario_flags(p: argparse.ArgumentParser) -> None:
    """Add ``--scenario`` and ``--set``, the flags :func:`scenario_from_args` reads."""
    p.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        help=f"preset ({', '.join(PRESETS)}) or a TOML file (default {DEFAULT_SCENARIO})",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario parameter (repeatable), e.g. --set n_mt=14",
    )


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario of ``--scenario`` and ``--set``, or a one-line error."""
    try:
        return load_scenario(args.scenario, **_parse_set(args.set or []))
    except ScenarioError as exc:
        fail(str(exc))


def episodes_from_args(args: argparse.Namespace, sc: Scenario) -> tuple[list[int], int]:
    """The seeds of ``--seeds`` and the slots per episode of ``--horizon`` (default
    the scenario's T), or a one-line error naming the flag (plugin subcommands too)."""
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        fail(f"--seeds: {exc}")
    if args.horizon is not None and args.horizon < 1:
        fail(f"--horizon must be >= 1, got {args.horizon}")
    return seeds, sc.horizon if args.horizon is None else args.horizon


def plot_paths(
    path: Path,
    sc: Scenario,
    uav: Any,
    mt: Any,
    title: str,
    planned: Any = None,
) -> None:
    """PNG of UAV paths ``(T+1, N, 3)`` and MT tracks ``(T+1, M, 3)`` seen from above;
    ``planned`` (same shape as ``uav``) adds a planner's relaxed plan, dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    for m in range(mt.shape[1]):
        ax.plot(mt[:, m, 0], mt[:, m, 1], color="0.6", lw=0.8)
        ax.plot(mt[-1, m, 0], mt[-1, m, 1], "o", color="0.4", ms=3)
    for n in range(uav.shape[1]):
        (line,) = ax.plot(uav[:, n, 0], uav[:, n, 1], lw=1.8, label=f"UAV {n}")
        ax.plot(uav[0, n, 0], uav[0, n, 1], "s", color=line.get_color())
        ax.plot(uav[-1, n, 0], uav[-1, n, 1], "^", color=line.get_color())
        if planned is not None:
            ax.plot(planned[:, n, 0], planned[:, n, 1], "--", lw=1.0, color=line.get_color())
    ax.set(xlim=(0, sc.area_side), ylim=(0, sc.area_side), xlabel="x [m]", ylabel="y [m]")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    legend = "■ start ▲ end; grey: MTs" + ("; dashed: plan" if planned is not None else "")
    ax.legend(loc="upper right", fontsize=8, title=legend, title_fontsize=7)
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)


#: The longest file or folder name the commands write [bytes]: room for a suffix
#: (``_summary.csv``) under the 255 bytes most file systems allow.
NAME_LIMIT = 230


def bounded_name(name: str, limit: int = NAME_LIMIT) -> str:
    """``name`` itself when it fits in ``limit`` bytes (UTF-8), else its head, ``~``
    and 8 hex digits of a hash of the whole name: still unique, and a valid file
    name however long a policy's run folder is named."""
    raw = name.encode()
    if len(raw) <= limit:
        return name
    head = raw[: limit - 9].decode(errors="ignore")
    return f"{head}~{hashlib.sha256(raw).hexdigest()[:8]}"


def episodes_dir(out: Path, name: str) -> Path:
    """``out/episodes/<name>``, the folder of a command's per-seed episode records
    (:func:`cached_episodes`), its name bounded (:func:`bounded_name`)."""
    return Path(out) / "episodes" / bounded_name(name)


def run_name(tag: str, *identity: Any) -> str:
    """``tag`` and 8 hex digits of a hash of the run's identity (the scenario's
    content, policy or method, horizon, seeds, options): the stem of a run's summary
    files, so that two different runs never write the same file and the same run
    rewrites its own. The identity is data (:func:`uavopt.cache.canonical`); the
    episodes' cache keys are :func:`uavopt.cache.result_key`'s."""
    from .cache import canonical

    blob = json.dumps(canonical(identity), sort_keys=True).encode()
    return bounded_name(f"{tag}_{hashlib.sha256(blob).hexdigest()[:8]}")


def report_episodes(
    rows: list[dict[str, Any]], csv_path: Path, header: str, columns: list[str], quiet: bool
) -> None:
    """Write the episode rows to ``csv_path``; unless ``quiet``, print ``header`` and a
    table of ``columns``."""
    write_csv(csv_path, rows)
    if not quiet:
        print(header)
        print(format_table([{c: r[c] for c in columns} for r in rows]))
    print(f"wrote {csv_path}")
