"""The result cache of every ``uavopt`` command: one key, checked reads, atomic writes.

A finished episode is stored as one JSON file, ``OUT/episodes/<tag>_<key>/seed_<s>.json``
(``uavopt simulate``, ``solve``, ``compare``, ``gap``, ``evaluate``) or a sweep's
``jobs/<param>=<value>/<method>_seed<s>_<key>.json`` (``uavopt sweep``, ``reproduce``),
and reused by the next command that asks for the same result. :func:`result_key`
builds every one of these keys from what changes a result:

- the scenario's full content (:meth:`uavopt.Scenario.to_dict`, every parameter);
- the method and the options it reads, as data (a dataclass as its fields, never
  its ``repr``);
- the horizon and, where the key names one episode, the seed;
- the SHA-256 of the bytes of any policy file the method loads (a retrained or
  replaced file is a new key);
- the code: the package version, a SHA-256 of every ``.py`` file of the ``uavopt``,
  ``solvers`` and ``rl`` packages (:func:`code_digest`, computed once per process),
  and the versions of Python and of the numerical libraries (numpy, scipy, torch,
  casadi, pymoo, cvxpy, clarabel). Any edit of the source, a comment included,
  starts a new cache: coarse, but a result is never served by code other than the
  code that would compute it now.

A stored file is read back only when it is a JSON object with the fields its command
needs, of the right types, the expected seed and a finished ``status``
(:data:`CACHED`); anything else (empty, truncated, another type, a folder in the
file's place) is named in one line on stderr, moved aside to ``<name>.corrupt`` and
computed again (:func:`load_record`). Rows are stored last and atomically
(:func:`store_record`), so an interrupted command leaves every finished episode and
no partial one.

Statuses (the values of :class:`solvers.result.Status`): ``optimal``, ``feasible``
(the episode ran to its end) and ``limit`` (a solver stopped at a deterministic
iteration or node limit, or a per-slot time limit the user set; recomputing gives
the same answer, so it is kept, labelled) are stored; ``failed`` is reported in its
row but never stored, so the next command tries again; ``interrupted`` stops the
command (:class:`KeyboardInterrupt`, exit 130) and is never stored.
"""

import dataclasses
import enum
import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import os
import platform
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from .io import atomic_write_text, check_interrupt, note_saved

__all__ = [
    "CACHED",
    "FAILED",
    "INTERRUPTED",
    "CorruptRecord",
    "cached_episodes",
    "canonical",
    "check_row",
    "code_digest",
    "code_version",
    "combined_status",
    "digest",
    "file_digest",
    "load_record",
    "move_aside",
    "policy_file",
    "result_key",
    "store_record",
]

#: statuses whose rows are stored and reused (:class:`solvers.result.Status` values)
CACHED = ("optimal", "feasible", "limit")
#: a solve that failed: reported in its row, never stored
FAILED = "failed"
#: a solve stopped by Ctrl-C: the command stops, nothing is stored
INTERRUPTED = "interrupted"

#: the packages whose source is hashed into every key (:func:`code_digest`)
CODE_PACKAGES = ("uavopt", "solvers", "rl")
#: libraries whose versions are part of every key (numbers may change with them)
LIBRARIES = ("numpy", "scipy", "torch", "casadi", "pymoo", "cvxpy", "clarabel")


#: the statuses from the worst to the best, for :func:`combined_status`
_ORDER = (INTERRUPTED, FAILED, "limit", "feasible")


def combined_status(*statuses: str) -> str:
    """The status of a result made of several solves: the worst of ``statuses``
    (interrupted, then failed, then limit, then feasible; any other, such as
    ``optimal``, ranks best)."""
    rank = {s: i for i, s in enumerate(_ORDER)}
    return min(statuses, key=lambda s: rank.get(s, len(_ORDER)))


class CorruptRecord(ValueError):
    """A stored record that is not what its command wrote (the message says why)."""


# -- the key -------------------------------------------------------------------


def canonical(obj: Any) -> Any:
    """``obj`` as plain JSON data: dataclasses as ``{"type": name, **fields}``,
    enums as their values, tuples and lists as lists, sets sorted, mappings with
    string keys, paths as strings, numpy scalars and arrays as Python numbers and
    lists.

    Raises:
        TypeError: an object that is none of these (a key is built from data, never
            from a ``repr``).
    """
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, enum.Enum):
        return canonical(obj.value)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return float(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: canonical(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        return {"type": type(obj).__name__, **fields}
    if isinstance(obj, Mapping):
        return {str(k): canonical(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [canonical(v) for v in obj]
    if isinstance(obj, set | frozenset):
        return sorted(canonical(v) for v in obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    to_dict = getattr(obj, "to_dict", None)  # a Scenario
    if callable(to_dict):
        return canonical(to_dict())
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy scalars and arrays
        return canonical(obj.tolist())
    raise TypeError(f"cannot key a {type(obj).__name__} ({obj!r:.60}): pass it as data")


def digest(obj: Any, length: int = 16) -> str:
    """The first ``length`` hex digits of the SHA-256 of ``obj``'s :func:`canonical`
    JSON (sorted keys, no spaces)."""
    blob = json.dumps(canonical(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


def _package_dir(name: str) -> Path | None:
    spec = importlib.util.find_spec(name)  # a top-level package: not imported
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


@functools.cache
def code_digest() -> str:
    """SHA-256 (hex) of every ``.py`` file of :data:`CODE_PACKAGES` (their relative
    paths and bytes, in sorted order), computed once per process. A package that is
    not installed counts as absent."""
    h = hashlib.sha256()
    for name in CODE_PACKAGES:
        root = _package_dir(name)
        if root is None:
            h.update(f"{name}:absent\n".encode())
            continue
        for path in sorted(root.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            h.update(f"{name}/{path.relative_to(root).as_posix()}\n".encode())
            h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


@functools.cache
def code_version() -> dict[str, Any]:
    """What in every key stands for the code: the ``uavopt`` version, the
    :func:`code_digest`, Python's and the :data:`LIBRARIES`' versions."""
    return {
        "uavopt": _version("uavopt"),
        "code": code_digest(),
        "python": platform.python_version(),
        "libraries": {lib: _version(lib) for lib in LIBRARIES},
    }


def file_digest(path: str | Path) -> str:
    """SHA-256 (hex) of the bytes of ``path``, read each time (a file rewritten within
    the clock's resolution keeps its modification time, so nothing is remembered)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def policy_file(name_or_path: str | Path) -> Path:
    """The file a learned policy is loaded from: a file, a run folder's
    ``policy.pt``, a shipped name found by an installed policy source
    (:data:`uavopt.policies.POLICY_SOURCES`, through its ``path``), or for a
    ``package.module:attribute`` object its module's source file.

    Raises:
        FileNotFoundError: none of these.
    """
    from . import policies

    if policies.is_object_ref(str(name_or_path)):  # package.module:attribute
        return policies.object_source(str(name_or_path))
    p = Path(name_or_path)
    if p.is_dir() and (p / "policy.pt").is_file():
        return p / "policy.pt"
    if p.is_file():
        return p
    reasons = []
    for source in policies._policy_sources():
        find = getattr(source, "path", None)
        if find is None:
            continue
        try:
            return Path(find(name_or_path))
        except FileNotFoundError as exc:
            reasons.append(str(exc))
    raise FileNotFoundError("; ".join(reasons) or f"no policy file {str(name_or_path)!r}")


def result_key(
    scenario: Any,
    method: str,
    horizon: int,
    options: Any = None,
    seed: int | None = None,
    policy: str | Path | None = None,
    length: int = 16,
) -> str:
    """The cache key (``length`` hex digits) of a result of ``method`` on
    ``scenario`` over ``horizon`` slots (module docstring).

    Args:
        scenario: a :class:`uavopt.Scenario` (keyed by its full content).
        method: the method's name (a heuristic, solver, command or policy name).
        options: everything else that changes the result, as data (dataclasses,
            dicts, numbers; :func:`canonical`): the options the method reads.
        seed: the episode's seed, or None for a folder of episodes (whose files
            are then named by their seed).
        policy: a policy file, run folder or shipped name the method loads; the
            SHA-256 of its bytes is part of the key (:func:`policy_file`).

    Raises:
        FileNotFoundError: ``policy`` names no file.
        TypeError: ``options`` holds something that is not data.
    """
    identity = {
        "scenario": canonical(scenario),
        "method": method,
        "horizon": int(horizon),
        "options": canonical(options),
        "seed": None if seed is None else int(seed),
        "policy": None if policy is None else file_digest(policy_file(policy)),
        "code": code_version(),
    }
    data = [] if policy is None else policy_data_files(policy)
    if data:  # the files a package.module:attribute object loads (its weights)
        identity["policy_data"] = [file_digest(p) if p.is_file() else None for p in data]
    return digest(identity, length)


#: the module attribute that lists the files a ``package.module:attribute`` policy
#: loads (weights, tables): their bytes join its results' cache key
KEY_FILES_ATTRIBUTE = "UAVOPT_KEY_FILES"


def policy_data_files(ref: str | Path) -> list[Path]:
    """The files a ``package.module:attribute`` reference's module names in its
    :data:`KEY_FILES_ATTRIBUTE` list (none for other references, or a module that
    names none)."""
    from . import policies

    if not policies.is_object_ref(str(ref)):
        return []
    module, _obj = policies._import_object(str(ref))
    return [Path(p) for p in getattr(module, KEY_FILES_ATTRIBUTE, ())]


# -- reading and writing records -----------------------------------------------


def _say(message: str) -> None:
    sys.stderr.write(f"uavopt: {message}\n")
    sys.stderr.flush()


def move_aside(path: Path, reason: str) -> None:
    """Move the unreadable ``path`` (a file or a folder) to ``<name>.corrupt`` (or
    ``<name>.corrupt.<n>`` when that exists) and say so in one line on stderr."""
    path = Path(path)
    target = path.with_name(path.name + ".corrupt")
    n = 1
    while target.exists():
        target = path.with_name(f"{path.name}.corrupt.{n}")
        n += 1
    try:
        os.replace(path, target)
    except OSError as exc:
        _say(f"{path} is unreadable ({reason}); could not move it aside "
             f"({exc.strerror or exc}); recomputing")  # fmt: skip
        return
    _say(f"{path} is unreadable ({reason}); moved to {target.name}, recomputing")


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def check_row(
    row: Any,
    numbers: Iterable[str] = (),
    strings: Iterable[str] = (),
    seed: int | None = None,
    status: bool = True,
) -> None:
    """Check a stored row: a JSON object with a number under each of ``numbers``, a
    string under each of ``strings``, ``seed`` (when given) under ``"seed"`` and
    (with ``status``) a stored status (:data:`CACHED`).

    Raises:
        CorruptRecord: naming the first field that is missing or of another type.
    """
    if not isinstance(row, dict):
        raise CorruptRecord(f"a JSON {type(row).__name__}, not an object")
    if seed is not None and (not _is_number(row.get("seed")) or row["seed"] != seed):
        raise CorruptRecord(f"seed {row.get('seed')!r}, expected {seed}")
    for k in numbers:
        if k not in row:
            raise CorruptRecord(f"no field {k!r}")
        if not _is_number(row[k]):
            raise CorruptRecord(f"field {k!r} is {row[k]!r}, not a number")
    for k in strings:
        if not isinstance(row.get(k), str):
            raise CorruptRecord(f"field {k!r} is {row.get(k)!r}, not a string")
    if status and row.get("status") not in CACHED:
        raise CorruptRecord(f"status {row.get('status')!r}, not one of {', '.join(CACHED)}")


def load_record(path: str | Path, check: Callable[[Any], None] | None = None) -> Any:
    """The JSON stored at ``path``, or None when there is none or it is unreadable:
    not UTF-8 JSON, a folder, or rejected by ``check`` (which raises
    :class:`CorruptRecord`, ``ValueError``, ``KeyError`` or ``TypeError``). An
    unreadable one is moved aside with one line on stderr (:func:`move_aside`)."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return None
    try:
        if path.is_dir():
            raise CorruptRecord("a folder, not a file")
        text = path.read_text(encoding="utf-8")
        if not text.strip():
            raise CorruptRecord("empty")
        record = json.loads(text)
        if check is not None:
            check(record)
    except json.JSONDecodeError as exc:
        move_aside(path, f"not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}")
        return None
    except UnicodeDecodeError:
        move_aside(path, "not UTF-8 text")
        return None
    except (CorruptRecord, ValueError, KeyError, TypeError) as exc:
        move_aside(path, str(exc) or type(exc).__name__)
        return None
    except OSError as exc:
        move_aside(path, exc.strerror or type(exc).__name__)
        return None
    return record


def store_record(path: str | Path, record: Any, sort_keys: bool = False) -> None:
    """Write ``record`` as JSON to ``path`` atomically (:func:`uavopt.io.atomic_path`;
    NaN and infinities as JSON's ``NaN``/``Infinity``, which :func:`load_record`
    reads back); after a Ctrl-C (:func:`uavopt.io.check_interrupt`, even one a
    solver caught) it raises :class:`KeyboardInterrupt` instead: a result computed
    while the command was being interrupted is never stored."""
    check_interrupt()
    atomic_write_text(path, json.dumps(record, sort_keys=sort_keys))


def cached_episodes(
    ep_dir: Path,
    seeds: list[int],
    horizon: int,
    run: Callable[[int, Callable[[int], None]], dict[str, Any]],
    desc: str,
    quiet: bool = False,
    reuse: Callable[[int], bool] = lambda seed: True,
    numbers: Iterable[str] = (),
    companions: Callable[[int], list[Path]] = lambda seed: [],
) -> list[dict[str, Any]]:
    """One row per seed: the stored ``ep_dir/seed_S.json`` where it is readable
    (:func:`check_row` with ``numbers``; every file of ``companions(S)`` a readable
    JSON list) and ``reuse(S)``, else ``run(S, progress)``.

    A row that ran is stored atomically, last (after whatever ``run`` wrote), when
    its ``status`` is one of :data:`CACHED`; a ``failed`` one is kept in the result
    (labelled) but not stored, with one line on stderr; an ``interrupted`` one
    raises :class:`KeyboardInterrupt` unstored. So an interrupted command loses no
    finished episode and stores no partial one. ``progress(k)`` advances a tqdm bar
    over the slots still to run.
    """
    from tqdm import tqdm

    numbers = tuple(numbers)

    def stored(seed: int) -> dict[str, Any] | None:
        path = ep_dir / f"seed_{seed}.json"
        row = load_record(path, lambda r: check_row(r, numbers, seed=seed))
        if row is None:
            return None
        for extra in companions(seed):
            if load_record(extra, _check_rows) is None:
                return None
        return row

    found = {s: stored(s) for s in seeds}
    todo = [s for s in seeds if found[s] is None or not reuse(s)]
    bar = tqdm(
        total=len(todo) * horizon, desc=desc, unit="slot", disable=quiet or not todo, leave=False
    )

    def progress(k: int) -> None:  # per slot: a Ctrl-C a solver caught stops here
        check_interrupt()
        bar.update(k)

    rows = []
    try:
        for seed in seeds:
            if seed not in todo:
                rows.append(found[seed])
                continue
            row = run(seed, progress)
            status = row["status"]  # every command's rows say how they ended
            if status == INTERRUPTED:
                raise KeyboardInterrupt
            if status in CACHED:
                store_record(ep_dir / f"seed_{seed}.json", row)
                done = sum((ep_dir / f"seed_{s}.json").is_file() for s in seeds)
                note_saved("episodes", ep_dir, f"{done} of {len(seeds)} episodes")
            else:
                bar.clear()
                _say(f"{desc} seed {seed} ended {status!r}: reported in its row, not "
                     "stored (it runs again next time)")  # fmt: skip
            rows.append(row)
    finally:
        bar.close()
    return rows


def _check_rows(rows: Any) -> None:
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise CorruptRecord("not a JSON list of objects")
