"""``uavopt gap``: how far a policy is from optimal, with certificates.

    uavopt gap --policy kmeans --scenario calibrated-v1 --seeds 0-2 --out results/
    uavopt gap --policy han-matd3-uavopt-v3 --seeds 0 --horizon 50 --references mpc

For any policy (a heuristic's name, a shipped learned policy, a run folder or a
``policy.pt``), per episode:

- **decision gap** (certified): along the policy's own trajectory, each slot's
  exact optimum and certified lower bound at the policy's positions and flight
  (:func:`solvers.gap.slot_gaps`); policy Σ C − Σ bound over the slots where the
  policy met δ_th and broke no other constraint. Slots where it missed δ_th are
  counted, split by whether δ_th was reachable at its positions.
- **optimality gap** (certified): policy Σ C(t) against the horizon lower bound over
  every policy (:func:`solvers.horizon_lower_bound`).
- **references** (``--references planner,mpc``): their Σ C(t) on the same seed,
  achieved costs, not bounds.

Writes ``<scenario>_<policy>_<id>_gap.csv`` (one row per episode),
``..._slots_seed<s>.csv`` (one row per slot) and ``..._gap.png`` (per-slot gap of
the first seed over time; per episode, the policy, the references and the bound).
Finished episodes are kept (atomically) and reused by the same command.
"""

import argparse
import json
from typing import Any

import numpy as np

import uavopt
from uavopt.io import save_figure

from .result import Status

__all__ = ["register"]

REFERENCES = ("planner", "mpc")
#: relaxations per slot solve when neither --node-limit nor --time-limit is given (a
#: node limit, not a clock: the same numbers under any load; RESULTS.md quotes 200)
DEFAULT_NODE_LIMIT = 200
SCREEN = ["seed", "policy_cost", "horizon_bound", "optimality_gap", "decision_gap",
          "slots", "missed_delta", "missed_reachable", "gap_note"]  # fmt: skip


def _policy(name: str, sc: uavopt.Scenario) -> tuple[Any, str]:
    """(policy, tag) of ``--policy``: a heuristic, or a learned policy (torch)."""
    from uavopt.clitools import fail

    try:
        policy = uavopt.policies.resolve_policy(name, sc)
    except (FileNotFoundError, ValueError) as exc:
        heuristics = ", ".join(sorted(uavopt.policies.POLICIES))
        fail(f"--policy: {exc} (or a heuristic: {heuristics})")
    return policy, uavopt.policies.policy_tag(name)


def _episode(
    sc, policy, seed, horizon, limits: tuple[float | None, int | None], refs, options, progress
) -> dict[str, Any]:
    from uavopt.cache import combined_status
    from uavopt.io import check_interrupt

    from .episodes import solve_episode
    from .gap import slot_gaps
    from .horizon_bound import episode_gap, horizon_lower_bound

    if hasattr(policy, "reset"):
        policy.reset()
    time_limit, node_limit = limits
    gaps = slot_gaps(sc, policy, seed, horizon, time_limit=time_limit, progress=progress,
                     node_limit=node_limit)  # fmt: skip
    s = gaps.summary()
    hb = horizon_lower_bound(sc, seed, horizon)
    cost = float(np.sum(gaps.policy_cost))
    # no gap where the policy broke a constraint the bound keeps (docs/bounds.md)
    opt_gap, gap_note = episode_gap(cost, hb.bound, gaps.violations)
    row: dict[str, Any] = {
        "seed": seed,
        "policy_cost": cost,
        "horizon_bound": hb.bound,
        "optimality_gap": opt_gap,
        "gap_note": gap_note,
        "decision_gap": s["relative_gap"],
        "slots": s["slots"],
        "missed_delta": s["slots_policy_missed_delta"],
        "missed_reachable": s["slots_missed_but_reachable"],
        "delta_out_of_reach": s["slots_infeasible"],
        "slot_limit_hit": s["slots_limit"],
        "slots_policy_cost": s["policy_cost"],
        "slots_bound": s["bound"],
    }
    ended = [str(st) for st in gaps.status]
    for ref in refs:
        # per slot: a Ctrl-C that IPOPT caught stops the reference (uavopt.io)
        ref_row, *_ = solve_episode(sc, ref, seed, horizon, options,
                                    progress=lambda _k: check_interrupt())  # fmt: skip
        row[f"{ref}_cost"] = float(ref_row["cost"])
        ended.append(ref_row["status"])
    # the worst of the slot solves' and the references' statuses (docs/cache.md)
    row["status"] = combined_status(*ended) if ended else Status.OPTIMAL
    return {"row": row, "slots": gaps.rows()}


def _plot(path, sc, name, horizon, episodes, refs) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.4))
    slots = episodes[0]["slots"]
    t = [r["slot"] for r in slots]
    ok = np.array(
        [r.get("policy_delta_ok", True) and r["status"] != Status.INFEASIBLE for r in slots]
    )
    gap = np.array([r["gap"] for r in slots])
    a.plot(t, np.where(ok, gap, np.nan), lw=1, label="policy C(t) − certified bound")
    missed = np.flatnonzero(~ok)
    if len(missed):
        a.scatter(missed, np.zeros(len(missed)), marker="|", color="C3", s=30,
                  label="δ_th missed (not counted)")  # fmt: skip
    a.set_xlabel("slot")
    a.set_ylabel("decision gap per slot")
    a.set_title(f"seed {episodes[0]['row']['seed']}", fontsize=9)
    a.legend(fontsize=7)
    seeds = [e["row"]["seed"] for e in episodes]
    series = [("policy", "policy_cost")] + [(r + " (reference)", f"{r}_cost") for r in refs]
    series.append(("horizon bound (certified)", "horizon_bound"))
    width = 0.8 / len(series)
    for i, (label, key) in enumerate(series):
        b.bar(np.arange(len(seeds)) + i * width, [e["row"][key] for e in episodes], width,
              label=label)  # fmt: skip
    b.set_xticks(np.arange(len(seeds)) + 0.4 - width / 2, [f"seed {s}" for s in seeds])
    b.set_ylabel("Σ C(t) (lower is better)")
    b.legend(fontsize=7)
    fig.suptitle(f"{sc.name}, {name}, {horizon} slots", fontsize=10)
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


def _cmd(args: argparse.Namespace) -> None:
    from uavopt.clitools import (
        cached_episodes,
        episodes_dir,
        episodes_from_args,
        fail,
        output_dir,
        report_episodes,
        run_name,
        scenario_from_args,
    )
    from uavopt.io import atomic_write_text, write_csv

    sc = scenario_from_args(args)
    seeds, horizon = episodes_from_args(args, sc)
    if args.time_limit is not None and args.node_limit is not None:
        fail("give --time-limit or --node-limit, not both")
    if args.node_limit is not None and args.node_limit < 1:
        fail(f"--node-limit must be an integer >= 1, got {args.node_limit}")
    if args.node_limit is None and args.time_limit is None:
        args.node_limit = DEFAULT_NODE_LIMIT
    if args.node_limit is None and args.time_limit <= 0:
        fail(f"--time-limit must be > 0, got {args.time_limit}")
    # a node limit alone: the numbers do not depend on the machine's speed or load
    limits = (args.time_limit, args.node_limit)
    refs = [r for r in (args.references or "").split(",") if r]
    bad = [r for r in refs if r not in REFERENCES]
    if bad:
        fail(f"--references: {', '.join(bad)} unknown; choose among {', '.join(REFERENCES)}")
    if refs:  # a reference named twice would be solved twice for one column
        from uavopt.clitools import distinct

        distinct(refs, "--references")
    out = output_dir(args.out)
    policy, name = _policy(args.policy, sc)
    options: dict[str, Any] = {}
    if refs:  # CasADi only when a reference is asked for
        from .planner import PlannerConfig

        options["planner"] = PlannerConfig()
    identity = [sc.to_dict(), args.policy, horizon, args.time_limit, refs]
    if args.node_limit is not None:  # (names without it stay those of earlier runs)
        identity = [sc.to_dict(), args.policy, horizon, {"node_limit": args.node_limit}, refs]
    # the episodes' key (uavopt.cache.result_key): the scenario, the policy (a learned
    # one's file bytes), the horizon, the slot solves' limits, the references and
    # their options, and the code
    from uavopt.cache import result_key

    from .episodes import is_learned

    gap_options = {"policy": args.policy, "time_limit": args.time_limit,
                   "node_limit": args.node_limit, "references": refs, **options}  # fmt: skip
    learned = args.policy if is_learned(args.policy) else None
    key = result_key(sc, "gap", horizon, gap_options, policy=learned)
    tag = f"{sc.name}_{name}"
    ep_dir = episodes_dir(out, f"{tag}_gap_{key}")
    stem = run_name(tag, *identity, seeds)

    def one(seed: int, progress: Any) -> dict[str, Any]:
        ep = _episode(sc, policy, seed, horizon, limits, refs, options, progress)
        write_csv(out / f"{stem}_slots_seed{seed}.csv", ep["slots"])
        atomic_write_text(ep_dir / f"seed_{seed}_slots.json", json.dumps(ep["slots"]))
        return ep["row"]

    def slots_file(seed: int) -> Any:
        return ep_dir / f"seed_{seed}_slots.json"

    # an episode is reused only with its per-slot file readable as well
    rows = cached_episodes(ep_dir, seeds, horizon, one, desc=f"gap {name}", quiet=args.quiet,
                           numbers=("policy_cost", "horizon_bound", "slots"),
                           companions=lambda seed: [slots_file(seed)])  # fmt: skip
    episodes = [{"row": r, "slots": json.loads(slots_file(r["seed"]).read_text())} for r in rows]
    report_episodes(
        rows,
        out / f"{stem}_gap.csv",
        f"scenario {sc.name}, policy {name}, {horizon} slots per episode\n"
        "optimality_gap = (Σ C − horizon bound) / |Σ C| and decision_gap (over the\n"
        "slots counted) are certified; missed_delta: slots below δ_th, missed_reachable:\n"
        "of those, where a decision at the policy's positions would have met it",
        SCREEN + [f"{r}_cost" for r in refs],
        args.quiet,
    )
    png = out / f"{stem}_gap.png"
    _plot(png, sc, name, horizon, episodes, refs)
    print(f"wrote {png}")


def register(sub: Any) -> None:
    """Add ``gap`` to the ``uavopt`` command's subparsers."""
    p = sub.add_parser(
        "gap",
        help="certified decision and optimality gaps of a policy (slot and horizon bounds)",
        description=__doc__.split("\n\n")[2],
    )
    from uavopt import methods

    p.add_argument("--policy", default="kmeans",
                   help="a registered policy (" + methods.describe(policies_only=True)
                   + "), a shipped learned policy, a run folder, a policy.pt or a "
                   "package.module:attribute object (default kmeans)")  # fmt: skip
    from uavopt.clitools import positive_number, scenario_flags

    scenario_flags(p)
    p.add_argument("--seeds", default="0-2", help="N, A-B or a comma list (default 0-2)")
    p.add_argument("--horizon", type=int, help="slots per episode (default: the scenario's T)")
    p.add_argument("--time-limit", type=positive_number,
                   help="per-slot limit [s] of the exact slot solve instead of "
                   "--node-limit (the numbers then depend on the machine's speed and "
                   "load; the bound stays certified where it is hit)")  # fmt: skip
    p.add_argument("--node-limit", type=int,
                   help="per-slot limit in relaxations (default "
                   f"{DEFAULT_NODE_LIMIT} unless --time-limit is given): the same "
                   "numbers on any machine and under any load (the bound stays "
                   "certified)")  # fmt: skip
    p.add_argument("--references", default="",
                   help="comma list of planner, mpc: their Σ C(t) beside (references, "
                   "not bounds; default none)")  # fmt: skip
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    p.set_defaults(func=_cmd)
