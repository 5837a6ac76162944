"""ms/update of two checkouts' learners, timed in alternation in one process.

    python benchmarks/rl_update_ab.py OLD_ROOT NEW_ROOT [--algos a,b] [--rounds 8]

``OLD_ROOT`` and ``NEW_ROOT`` are repository roots (folders holding ``rl/``), e.g. a
worktree of ``main`` and this one. Both :class:`rl.learner.Learner` (same config and
seed) update on the same 8 batches of 256 transitions, sampled once from a replay
buffer filled by the environments (paper scale, calibrated-v1). Rounds of
``--updates`` updates alternate between the two, so that whatever else runs on the
machine slows both alike; the best and the median round are reported. Before timing,
the largest relative parameter difference after 10 identical updates is printed (the
same networks and losses: float32 round-off, amplified by Adam where a gradient is
round-off itself). torch runs on one CPU thread (``--threads``).
"""

import argparse
import importlib
import importlib.util
import sys
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from benchmarks._timing import load_package  # noqa: E402
from rl.buffer import ReplayBuffer  # noqa: E402
from rl.config import ALGORITHMS  # noqa: E402
from rl.learner import Learner  # noqa: E402
from rl.train import as_tensors, buffer_fields, dims_of, make_env  # noqa: E402
from uavopt.io import format_table  # noqa: E402


def load_learner_module(alias: str, root: Path) -> ModuleType:
    """``root/rl`` imported as the package ``alias`` (beside this checkout's ``rl``);
    returns its ``learner`` module."""
    load_package(alias, root, "rl")
    return importlib.import_module(f"{alias}.learner")


def batches(name: str, n: int = 8, size: int = 256) -> list[dict[str, torch.Tensor]]:
    """``n`` batches of one algorithm's fields from a buffer filled by 8 environments."""
    sc = uavopt.load_scenario("calibrated-v1")
    cfg = ALGORITHMS[name]
    dims = dims_of(sc, cfg)
    cpu = torch.device("cpu")
    actor = Learner(cfg, dims, "cpu", seed=0)
    env = make_env(sc, cfg, 8, 0, None)
    buf = ReplayBuffer(4 * size, buffer_fields(cfg, dims, sc), "cpu")
    cur = as_tensors(env.reset(), cfg, cpu)
    while len(buf) < 2 * size:
        a = actor.act(cur["obs"], "explore")
        out, r, term, _tr, info = env.step(dims.to_env(a).double().numpy())
        nxt = as_tensors(info.get("final", out), cfg, cpu)
        tr = {**cur, **{f"next_{k}": v for k, v in nxt.items()}, "action": a}
        tr["reward"] = torch.tensor(np.array(r)[:, 0], dtype=torch.float32)
        tr["terminated"] = torch.tensor(np.array(term), dtype=torch.float32)
        buf.add(tr)
        cur = as_tensors(out, cfg, cpu) if "final" in info else nxt
    gen = torch.Generator().manual_seed(1)
    return [buf.sample(size, gen) for _ in range(n)]


def ms_per_update(learner: object, bs: list[dict[str, torch.Tensor]], updates: int) -> float:
    """Mean ms of ``updates`` consecutive updates of ``learner`` on the batches in turn."""
    start = time.perf_counter()
    for i in range(updates):
        learner.update(bs[i % len(bs)])
    return (time.perf_counter() - start) / updates * 1e3


def compare(name: str, old: ModuleType, new: ModuleType, rounds: int, updates: int) -> dict:
    cfg = ALGORITHMS[name]
    dims = dims_of(uavopt.load_scenario("calibrated-v1"), cfg)
    bs = batches(name)
    lo, ln = old.Learner(cfg, dims, "cpu", seed=0), new.Learner(cfg, dims, "cpu", seed=0)
    for i in range(10):
        lo.update(bs[i % len(bs)])
        ln.update(bs[i % len(bs)])
    diff = max(
        float((p - q).abs().max() / (p.abs().max() + 1e-12))
        for net in ("actor", "critic", "actor_t", "critic_t")
        for p, q in zip(getattr(lo, net).parameters(), getattr(ln, net).parameters(), strict=True)
    )

    t_old, t_new = [], []
    for _ in range(rounds):
        t_old.append(ms_per_update(lo, bs, updates))
        t_new.append(ms_per_update(ln, bs, updates))
    t_old.sort()
    t_new.sort()
    return {
        "algorithm": name,
        "old best": t_old[0],
        "new best": t_new[0],
        "old median": t_old[len(t_old) // 2],
        "new median": t_new[len(t_new) // 2],
        "speed-up (best)": t_old[0] / t_new[0],
        "max rel param diff": diff,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old", type=Path, help="repository root of the baseline")
    p.add_argument("new", type=Path, help="repository root of the candidate")
    p.add_argument("--algos", default=",".join(ALGORITHMS), help="comma list")
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--updates", type=int, default=10, help="updates per round")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    old = load_learner_module("rl_old", args.old.resolve())
    new = load_learner_module("rl_new", args.new.resolve())
    rows = [compare(a, old, new, args.rounds, args.updates) for a in args.algos.split(",")]
    print(
        f"ms/update, calibrated-v1 (N=3, M=10), batch 256, {args.threads} torch thread(s); "
        f"old={args.old} new={args.new}, {args.rounds} alternating rounds of {args.updates}"
    )
    print(format_table(rows, floatfmt=".4g"))


if __name__ == "__main__":
    main()
