"""``uavopt solve-slot``: the slot solver from the command line.

Registered as a plugin of the ``uavopt`` command (entry point group
``uavopt.commands``), so that :mod:`uavopt` never imports :mod:`solvers`.
"""

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

import uavopt
from uavopt.io import atomic_write_text, format_table
from uavopt.rollout import state_after

from .result import Status
from .slot import METHODS, solve_slot

__all__ = ["register"]


def _table(sc: uavopt.Scenario, state: uavopt.State, dec: uavopt.Decision) -> list[dict]:
    m = uavopt.evaluate_slot(sc, state, dec)
    rows = []
    for i in range(sc.n_mt):
        off = int(dec.offload[i])
        rows.append(
            {
                "mt": i,
                "offload": "local" if off < 0 else f"uav_{off}",
                "migrate": "-" if dec.migrate[i] < 0 else f"uav_{int(dec.migrate[i])}",
                "bw [MHz]": float(dec.bw[i]) / 1e6 if off >= 0 else 0.0,
                "bw_mig [MHz]": float(dec.bw_mig[i]) / 1e6 if dec.migrate[i] >= 0 else 0.0,
                "cpu [GHz]": float(dec.cpu[i]) / 1e9 if off >= 0 else 0.0,
                "latency [s]": float(m.latency[i]),
                "delta": float(m.task_similarity[i]),
            }
        )
    return rows


def _cmd(args: argparse.Namespace) -> None:
    from uavopt.clitools import fail, output_file, scenario_from_args

    sc = scenario_from_args(args)
    if args.json is not None:  # before the work: a bad path must not cost a solve
        output_file(args.json, "--json")
    if args.seed < 0 or args.slot < 0:
        fail("--seed and --slot must be >= 0")
    if args.slot >= sc.horizon:
        fail(f"--slot must be below the horizon T = {sc.horizon}, got {args.slot}")
    # the state reached by k-means hover (slot 0 is the reset state)
    state = state_after(sc, uavopt.policies.kmeans_hover, args.seed, args.slot)
    sol = solve_slot(sc, state, method=args.method, gap=args.gap, time_limit=args.time_limit)
    out: dict[str, Any] = {
        "scenario": sc.name,
        "seed": args.seed,
        "slot": args.slot,
        "method": args.method,
        "status": sol.status,
        "cost": sol.cost,
        "bound": sol.bound,
        "gap": sol.gap,
        "nodes": sol.nodes,
        "time": sol.time,
        "shortfall": sol.shortfall,
    }
    if sol.decision is not None:
        rows = _table(sc, state, sol.decision)
        print(format_table(rows, floatfmt=".4g"))
        out["decision"] = {
            k: np.asarray(getattr(sol.decision, k)).tolist()
            for k in ("offload", "migrate", "bw", "bw_mig", "cpu", "speed", "heading", "pitch")
        }
        out["similarity"] = float(uavopt.evaluate_slot(sc, state, sol.decision).similarity)
    print(
        f"status {sol.status}  cost C(t) = {sol.cost:.9g}  bound = {sol.bound:.9g}  "
        f"gap = {sol.gap:.2e}  nodes = {sol.nodes}  time = {sol.time:.3f} s"
    )
    if sol.status == Status.INFEASIBLE:
        print(f"δ_th = {sc.delta_th} is out of reach by {sol.shortfall:.4g} (proven)")
    elif sol.status == Status.LIMIT:
        print("no decision meeting δ_th and the batteries found within the limit (not proven)")
    if args.json is not None:
        atomic_write_text(Path(args.json), json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")


def register(sub: Any) -> None:
    """Add ``solve-slot`` to the ``uavopt`` command's subparsers."""
    p = sub.add_parser("solve-slot", help="solve one slot exactly (or bound / round it)")
    from uavopt.clitools import nonnegative_number, positive_number, scenario_flags

    scenario_flags(p)
    p.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    p.add_argument(
        "--slot", type=int, default=0, help="slot index, reached by k-means hover (default 0)"
    )
    from uavopt import methods

    def text(name: str) -> str:
        m = methods.get(f"slot-{name}")
        return f"{name}: {m.summary}" + (" (certifies a lower bound)" if m.certifies_bound else "")

    p.add_argument(
        "--method",
        choices=METHODS,
        default="exact",
        help="; ".join(text(n) for n in METHODS) + " (default exact)",
    )
    p.add_argument(
        "--gap",
        type=nonnegative_number,
        default=1e-6,
        help="relative gap at which the search stops, finite, >= 0 (default 1e-6)",
    )
    p.add_argument("--time-limit", type=positive_number, help="seconds, finite, > 0 (default none)")
    p.add_argument("--json", metavar="PATH", help="write the result as JSON")
    p.set_defaults(func=_cmd)
