"""What stands between the HAN learners' update and 15 ms on this CPU: measured bounds.

    python benchmarks/rl_update_bounds.py [--algos han-matd3] [--rounds 6] [--no-compile]

For each algorithm, learners of the same config and seed update on the same batches
(those of ``benchmarks/rl_update_ab.py``), in rounds of ``--updates`` updates that
alternate between the variants, so that the rest of the machine slows all alike:

- ``eager``: this checkout's :meth:`rl.learner.Learner.update`;
- ``no attention``: the same update with every HAN encoder's node-level attention
  (:meth:`rl.han.HANEncoder._attend`: scores, masked softmax, the weighted neighbour
  sum, and their backward) replaced by fixed tensors that cost nothing. Its time is a
  lower bound of what any faster attention (a fused kernel included) can reach, the
  rest of the update unchanged. Its numbers are not a learner's: timing only;
- ``compiled``: the actors' forward and the critics' ``embed`` and ``value`` through
  ``torch.compile`` (inductor, C++ code built with the machine's compiler; the noise
  draws, the batch packing and the optimisers stay eager). The first two updates,
  which compile, are timed apart (``compile s``: with whatever inductor's on-disk
  cache holds from earlier runs, so a first run takes longer). Skipped with
  ``--no-compile``.

Reported: best and median ms/update of the rounds and each variant's speed-up over
``eager``. torch runs on one CPU thread (``--threads``).
"""

import argparse
import sys
import time
import types
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from benchmarks.rl_update_ab import batches, ms_per_update  # noqa: E402
from rl.config import ALGORITHMS  # noqa: E402
from rl.han import HANEncoder, PackedNeighbourhood  # noqa: E402
from rl.learner import Learner  # noqa: E402
from rl.train import dims_of  # noqa: E402
from uavopt.io import format_table  # noqa: E402


def _fixed_attention(
    self: HANEncoder,
    pk: PackedNeighbourhood,
    h_self: torch.Tensor,
    s_row: torch.Tensor,
    a_src: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:meth:`HANEncoder._attend`'s outputs as constants of the right shapes (made
    once per shape; uniform weights, no gradient): the attention at zero cost."""
    n_p, b, t, k, c = pk.u.shape
    key = (n_p, b, t, k, c)
    cache = self.__dict__.setdefault("_fixed_cache", {})
    if key not in cache:
        h, dh = self.heads, self.dh
        like = dict(dtype=h_self.dtype, device=h_self.device)
        cache[key] = (
            torch.full((n_p, k + 1, b, t, h), 1.0 / (k + 1), **like),
            torch.full((n_p, b, t, h, c), 0.1, **like),
            torch.full((n_p, b, t, h, dh), 0.1, **like),
        )
    return cache[key]


def without_attention(learner: Learner) -> Learner:
    """``learner`` with every HAN encoder's attention replaced by :func:`_fixed_attention`."""
    for net in (learner.actor, learner.actor_t, learner.critic, learner.critic_t):
        if net.enc is not None:
            net.enc._attend = types.MethodType(_fixed_attention, net.enc)
    return learner


def compiled(learner: Learner) -> Learner:
    """``learner`` with the actors' forward and the critics' embed and value compiled.

    Every learner (and grad mode) compiles its own graphs of the same functions: the
    recompile limit is raised so that none of them falls back to eager."""
    torch._dynamo.config.recompile_limit = 64
    for actor in (learner.actor, learner.actor_t):
        actor.forward = torch.compile(actor.forward)
    for critic in (learner.critic, learner.critic_t):
        critic.embed = torch.compile(critic.embed)
        critic.value = torch.compile(critic.value)
    return learner


def measure(name: str, rounds: int, updates: int, compile_: bool) -> list[dict]:
    cfg = ALGORITHMS[name]
    dims = dims_of(uavopt.load_scenario("calibrated-v1"), cfg)
    bs = batches(name)
    variants: dict[str, Learner] = {"eager": Learner(cfg, dims, "cpu", seed=0)}
    if cfg.encoder == "han":
        variants["no attention"] = without_attention(Learner(cfg, dims, "cpu", seed=0))
    compile_s = {}
    if compile_:
        learner = compiled(Learner(cfg, dims, "cpu", seed=0))
        start = time.perf_counter()
        learner.update(bs[0])
        learner.update(bs[1])  # the actor step's graphs
        compile_s["compiled"] = time.perf_counter() - start
        variants["compiled"] = learner

    for learner in variants.values():  # warm-up: allocator, caches
        ms_per_update(learner, bs, updates)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(rounds):
        for key, learner in variants.items():
            times[key].append(ms_per_update(learner, bs, updates))
    best = {k: min(v) for k, v in times.items()}
    return [
        {
            "algorithm": name,
            "variant": key,
            "best ms": best[key],
            "median ms": sorted(v)[len(v) // 2],
            "speed-up (best)": best["eager"] / best[key],
            "compile s": compile_s.get(key, ""),
        }
        for key, v in times.items()
    ]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", default="han-matd3", help="comma list (default han-matd3)")
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--updates", type=int, default=10, help="updates per round")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-compile", action="store_true", help="skip the torch.compile variant")
    args = p.parse_args(argv)
    unknown = sorted(set(args.algos.split(",")) - set(ALGORITHMS))
    if unknown:
        p.error(f"unknown algorithms {unknown}; choose from {sorted(ALGORITHMS)}")
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    rows = []
    for name in args.algos.split(","):
        rows += measure(name, args.rounds, args.updates, not args.no_compile)
    took = time.perf_counter() - start
    print(
        f"ms/update, calibrated-v1 (N=3, M=10), batch 256, {args.threads} torch thread(s), "
        f"{args.rounds} alternating rounds of {args.updates} ({took:.0f} s in all)"
    )
    print(format_table(rows, floatfmt=".4g"))


if __name__ == "__main__":
    main()
