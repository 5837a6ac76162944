"""Where a scale run's actor is pulled: its loss's gradient split by source, at the
run's own replay states.

    python benchmarks/actor_gradients.py --run RUN [--batch 4096] [--markdown]

For a checkpointed ``uavopt train-scale`` run (TD3 or DDPG), on a batch of its replay
buffer: the per-sample gradient of each term the actor ascends, with respect to the
actor's pre-activations of the flight (x, y, altitude) and of the offloading scores:
the critic's value ``G`` (or ``Q``), the known slot cost ``-C̃`` (``known_cost``), the
placement term ``F`` (``shaping``) and the pre-activation penalty (``preact_penalty``).
Per term and entry: the batch mean (the pull the update follows), the mean absolute
value (its size per sample) and the share of samples pulling upwards. A term whose mean
is small against another's cannot move the actor, whatever its sign.
"""

import argparse
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uavopt.clitools import fail  # noqa: E402
from uavopt.io import format_table, write_csv  # noqa: E402


def gradient_parts(run: Path, batch: int, seed: int) -> list[dict[str, Any]]:
    import torch

    from benchmarks._runs import replay_batch
    from rl.nets import squash
    from rl.scale import _critic_action, actor_forward, critic_embed

    why = "the split is for TD3 and DDPG actors"
    cfg, tr, b = replay_batch(run, batch, seed, ("td3", "ddpg"), why)
    lr = tr.learner
    n = b["obs"].shape[0]
    x = critic_embed(lr.critic, lr.critic.prepare(lr.critic_in(b))).detach()
    pre = actor_forward(lr.actor, b["obs"]).detach().requires_grad_(True)
    members = 1 if cfg.update == "td3" else None
    terms: dict[str, Any] = {
        "critic": lambda a: lr.critic.value(x, _critic_action(lr, a), members=members)[..., 0]
    }
    if lr.known is not None:
        terms["known cost -C̃"] = lambda a: lr.known.relaxed_reward(b, a)
        if lr.known.shaping:
            terms["placement F"] = lambda a: lr.known.shaping_term(b, "", a)
    grads = {}
    for name, fn in terms.items():
        a, _ = squash(cfg, lr.dims, pre, "train", torch.Generator().manual_seed(seed + 1))
        (g,) = torch.autograd.grad(fn(a).sum(), pre)  # per sample: the sum's gradient
        grads[name] = g
    if cfg.learning.preact_penalty > 0:  # the ascent direction of -w Σ pre²
        grads["preact penalty"] = -2.0 * cfg.learning.preact_penalty * pre.detach()
    m = lr.dims.n_mt
    entries = {"flight x": slice(0, 1), "flight y": slice(1, 2), "altitude": slice(2, 3),
               "offloading scores": slice(3, 3 + m)}  # fmt: skip
    rows = []
    for name, g in grads.items():
        for entry, sl in entries.items():
            v = g[..., sl]
            rows.append({"term": name, "entry": entry, "mean": float(v.mean()),
                         "mean |.|": float(v.abs().mean()),
                         "share > 0": float((v > 0).float().mean())})  # fmt: skip
    alt = torch.tanh(pre.detach()[..., 2])
    rows.append({"term": "(the actor's altitude action)", "entry": "altitude",
                 "mean": float(alt.mean()), "mean |.|": float(alt.abs().mean()),
                 "share > 0": float((alt > 0).float().mean())})  # fmt: skip
    print(f"{run.name}: {n} replay samples, {cfg.name}, per-sample gradients on the "
          "actor's pre-activations")  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, type=Path, help="a uavopt train-scale run folder")
    p.add_argument("--batch", type=int, default=4096, help="replay samples (default 4096)")
    p.add_argument("--seed", type=int, default=0, help="the batch's draw (default 0)")
    p.add_argument("--markdown", action="store_true", help="a Markdown table")
    p.add_argument("--out", type=Path, help="also write the rows as CSV")
    a = p.parse_args(argv)
    if a.batch < 1:
        fail(f"--batch must be >= 1, got {a.batch}")
    rows = gradient_parts(a.run, a.batch, a.seed)
    print(format_table(rows, markdown=a.markdown))
    if a.out:
        write_csv(a.out, rows)
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
