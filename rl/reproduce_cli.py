"""``uavopt reproduce``: the paper's evaluation figures, with bounds and references.

    uavopt reproduce --quick --out results/     # minutes: 30 slots, 2 seeds, heuristics
    uavopt reproduce --full --out results/      # hours, resumable: T slots, 5 seeds, MPC

Writes, under ``OUT/reproduce_<profile>/``: ``convergence.png`` (learning curves of
every algorithm from the committed training outputs, ``--rl-outputs``, with k-means
and, in --full, MPC run on the learners' evaluation seeds, and the certified upper
bound on the return), ``n_mt.png``, ``bw_uav.png``, ``f_uav.png`` (latency,
similarity, energy and Σ C(t) against the number of MTs, the UAV bandwidth and CPU,
with the certified horizon lower bound, and each method's gap to it),
``attention.png`` (the shipped HAN-MATD3 policy's UAV-UAV attention per pair),
``reproduce.csv`` and ``reproduce.md``. Every episode and bound is written to its own
file as it ends: the same command resumes an interrupted run (:mod:`rl.reproduce`).
"""

import argparse
import time
from pathlib import Path
from typing import Any

__all__ = ["RL_OUTPUTS", "default_rl_outputs", "register"]

#: The committed training outputs the learning curves come from, relative to the
#: repository root (``benchmarks/rl_curves.py run --done`` writes such a folder).
RL_OUTPUTS = "benchmarks/results/learners"


def default_rl_outputs() -> Path:
    """:data:`RL_OUTPUTS` in the repository this package runs from (an editable
    install or a clone), whatever the current folder."""
    return Path(__file__).resolve().parents[1] / RL_OUTPUTS


def _rl_outputs(flag: str | None) -> Path:
    """The folder of ``--rl-outputs`` (relative to the current folder), or the
    repository's committed one when the flag is left out; one line (exit 2) when it
    is not a folder."""
    from uavopt.clitools import fail

    if flag is None:
        path = default_rl_outputs()
        if not path.is_dir():
            fail(f"--rl-outputs: the committed training outputs ({RL_OUTPUTS} of the "
                 f"uavopt repository) are not beside this installation ({path}); give "
                 "--rl-outputs FOLDER")  # fmt: skip
        return path
    if not flag.strip():
        fail("--rl-outputs is empty; give a folder of training outputs")
    path = Path(flag)
    if not path.is_dir():
        fail(f"--rl-outputs: {path} is not a folder of training outputs "
             "(benchmarks/rl_curves.py run --done writes one)")  # fmt: skip
    return path


def _cmd(args: argparse.Namespace) -> None:
    from uavopt.clitools import fail, output_dir

    from .reproduce import PROFILES, reproduce

    if args.quick == args.full:
        fail("choose one of --quick (minutes) and --full (hours, resumable)")
    if args.workers < 1:
        fail(f"--workers must be >= 1, got {args.workers}")
    rl_outputs = _rl_outputs(args.rl_outputs)
    name = "quick" if args.quick else "full"
    profile = PROFILES[name]
    out = output_dir(args.out) / f"reproduce_{name}"
    say = (lambda _msg: None) if args.quiet else (lambda msg: print(msg, flush=True))
    say(f"reproduce --{name}: {profile.horizon or 'T'} slots, seeds {list(profile.seeds)}, "
        f"methods {', '.join(profile.methods)}; sweeps "
        + "; ".join(f"{k} {list(v)}" for k, v in profile.sweeps.items())
        + f"; files in {out}")  # fmt: skip
    start = time.perf_counter()
    try:
        written = reproduce(profile, out, rl_outputs, args.preset, args.backend, args.workers,
                            args.address, say)  # fmt: skip
    except (ImportError, ConnectionError) as exc:  # no Ray; no cluster at --address
        fail(str(exc))
    say(f"done in {time.perf_counter() - start:.0f} s")
    for path in written:
        print(f"wrote {path}")


def register(sub: Any) -> None:
    """Add ``reproduce`` to the ``uavopt`` command's subparsers."""
    p = sub.add_parser(
        "reproduce",
        help="the paper's evaluation figures with bounds and references (--quick or --full)",
        description=__doc__.split("\n\n")[2],
    )
    p.add_argument("--quick", action="store_true", help="minutes: 30 slots, seeds 0-1")
    p.add_argument("--full", action="store_true", help="hours, resumable: T slots, seeds 0-4")
    p.add_argument("--rl-outputs",
                   help="training outputs of benchmarks/rl_curves.py (default: the "
                   f"repository's {RL_OUTPUTS}, from any folder)")  # fmt: skip
    p.add_argument("--preset", default="uavopt-v6", help="the training preset of the curves")
    from solvers.sweep import BACKENDS

    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local processes (default) or Ray tasks")  # fmt: skip
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    p.add_argument("--address", help="a running Ray cluster's address (--backend ray)")
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd)
