"""Small I/O helpers: atomic writes (text, CSV, figures), seed lists, CSV tables.

Every output of ``uavopt`` goes through :func:`atomic_path`: a temporary file beside
the target, then an atomic rename, so that a reader (or the next command) never
sees a half-written file. A write that fails (a full disk, no permission) raises
:class:`WriteError` naming the target; the ``uavopt`` command reports it in one line
with exit status 2.
"""

import contextlib
import csv
import io
import json
import os
import tempfile
import threading
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "INTERRUPT_SEEN",
    "SAVED",
    "WriteError",
    "atomic_path",
    "atomic_write_text",
    "check_interrupt",
    "format_seeds",
    "format_table",
    "note_saved",
    "on_sigint",
    "parse_seeds",
    "read_json",
    "save_figure",
    "write_csv",
]


#: Set by :func:`on_sigint` (the ``uavopt`` command's SIGINT handler) at the first
#: Ctrl-C; a library that swallows the :class:`KeyboardInterrupt` (CasADi stops an
#: IPOPT solve and returns) leaves it set, and :func:`check_interrupt` raises again.
INTERRUPT_SEEN = threading.Event()


def on_sigint(signum: int, frame: Any) -> None:
    """SIGINT handler: remember the interruption (:data:`INTERRUPT_SEEN`) and raise
    :class:`KeyboardInterrupt`, as Python's default handler does."""
    INTERRUPT_SEEN.set()
    raise KeyboardInterrupt


def check_interrupt() -> None:
    """Raise :class:`KeyboardInterrupt` if a Ctrl-C arrived (:data:`INTERRUPT_SEEN`),
    even one a library caught: called between slots and before a result is stored,
    so that an interrupted computation never becomes a stored result."""
    if INTERRUPT_SEEN.is_set():
        raise KeyboardInterrupt


#: What a long command has saved so far, for the message of an interruption:
#: ``{what: (where, how much)}``, filled by :func:`note_saved`.
SAVED: dict[str, tuple[str, str]] = {}


def note_saved(what: str, where: str | Path, amount: str) -> None:
    """Record that ``amount`` of ``what`` (episodes, a checkpoint) is safely written
    under ``where``; ``uavopt``'s Ctrl-C message reports it."""
    SAVED[what] = (str(where), amount)


def _umask_mode() -> int:
    """The mode a newly created file gets under the process's umask (0o644 at 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


class WriteError(OSError):
    """An output that could not be written: ``path`` is the file meant, ``reason``
    what the system said (e.g. "No space left on device")."""

    def __init__(self, path: str | Path, reason: str, errno: int | None = None) -> None:
        super().__init__(errno, reason, str(path))
        self.path, self.reason = Path(path), reason

    def __str__(self) -> str:
        return f"cannot write {self.path}: {self.reason}"


def _write_error(path: Path, exc: OSError) -> WriteError:
    return WriteError(path, exc.strerror or str(exc) or type(exc).__name__, exc.errno)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[str]:
    """A temporary file beside ``path`` (parent folders created) for the caller to
    write; on success it gets the mode of a file created under the umask (mkstemp's
    are 0600) and replaces ``path`` atomically, so that a reader never sees a
    half-written file; on any error or interruption it is removed and ``path`` is
    left as it was.

    Raises:
        WriteError: the folder, the temporary file or the rename failed, or the
            caller's write raised an :class:`OSError` (a full disk: ENOSPC); it
            names ``path``, not the temporary file.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
    except OSError as exc:
        raise _write_error(path, exc) from None
    try:
        yield tmp
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and not isinstance(exc, WriteError):
            raise _write_error(path, exc) from None
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (:func:`atomic_path`), so that an
    interrupted run never leaves a half-written result behind."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


def read_json(path: str | Path) -> Any:
    """The JSON at ``path`` (no checks; cached results are read with
    :func:`uavopt.cache.load_record`, which names and moves aside a bad file)."""
    return json.loads(Path(path).read_text())


def save_figure(fig: Any, path: str | Path, **savefig: Any) -> None:
    """``fig.savefig`` to ``path`` atomically (:func:`atomic_path`): a full disk or
    an interruption leaves the previous figure or none, never a truncated or empty
    one. The format is ``path``'s suffix (``.png``, ``.pdf``, ``.svg``);
    ``savefig`` goes to matplotlib (``dpi``, ``bbox_inches``). The figure stays
    open (the caller closes it).

    Raises:
        WriteError: as :func:`atomic_path`.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, **savefig)


def write_csv(path: str | Path, rows: Sequence[dict[str, Any]]) -> None:
    """Rows (dicts) as a CSV file, written atomically. The columns are every key in
    order of first appearance; a row without a column leaves it empty."""
    buf = io.StringIO()
    fields = list(dict.fromkeys(k for row in rows for k in row))
    writer = csv.DictWriter(buf, fieldnames=fields, restval="")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


#: The most seeds one list may name (a run per seed; more is a typo or a sweep).
MAX_SEEDS = 10_000


def format_seeds(seeds: Iterable[int]) -> str:
    """The inverse of :func:`parse_seeds`: runs of consecutive seeds as ``A-B``,
    the rest as a comma list (``(1000, 1001, 1002)`` -> ``"1000-1002"``)."""
    parts: list[str] = []
    run: list[int] = []
    for s in [int(x) for x in seeds] + [None]:  # type: ignore[list-item]
        if run and (s is None or s != run[-1] + 1):
            parts.append(str(run[0]) if len(run) == 1 else f"{run[0]}-{run[-1]}")
            run = []
        if s is not None:
            run.append(s)
    return ",".join(parts)


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,3,7"``, ``"2"`` and mixes like ``"0-2,9"``.

    Raises:
        ValueError: naming the offending part and the allowed forms, or a list of
            more than :data:`MAX_SEEDS` seeds.
    """
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part[1:]:
                lo, hi = part.split("-", 1)
                a, b = int(lo), int(hi)
                if b < a:
                    raise ValueError
                if len(seeds) + b - a + 1 > MAX_SEEDS:
                    raise OverflowError
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
        except OverflowError:
            raise ValueError(
                f"bad seed list {text!r}: at most {MAX_SEEDS} seeds per run, {part!r} alone "
                f"names {b - a + 1}; split the work into several runs"
            ) from None
        except ValueError:
            raise ValueError(
                f"bad seed list {text!r} at {part!r}: use N, A-B (A <= B) or a comma list "
                "of those, e.g. 0-4 or 0,2,5"
            ) from None
    if len(seeds) > MAX_SEEDS:
        raise ValueError(f"bad seed list {text!r}: at most {MAX_SEEDS} seeds per run")
    if any(s < 0 for s in seeds):
        raise ValueError(f"bad seed list {text!r}: seeds must be >= 0")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"bad seed list {text!r}: a seed appears twice")
    return seeds


def format_table(
    rows: Sequence[dict[str, Any]], floatfmt: str = ".4g", markdown: bool = False
) -> str:
    """A plain aligned text table of ``rows`` (dicts with the same keys), or a
    Markdown one."""
    if not rows:
        return "(no rows)"
    cols = list(rows[0])

    def fmt(v: Any) -> str:
        return format(v, floatfmt) if isinstance(v, float) else str(v)

    cells = [[fmt(r[c]) for c in cols] for r in rows]
    if markdown:
        out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        out += ["| " + " | ".join(v.strip() for v in row) + " |" for row in cells]
        return "\n".join(out)
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    line = "  ".join(c.rjust(w) for c, w in zip(cols, widths, strict=True))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(out)
