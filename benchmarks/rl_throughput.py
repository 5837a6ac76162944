"""Gradient updates/s and environment steps/s of every registered learner.

    python benchmarks/rl_throughput.py [--seconds 6] [--num-envs 8] [--device cpu]

Paper scale (calibrated-v1: N = 3, M = 10), batch 256, the paper's network sizes of
:mod:`rl.config` (the defaults). For each algorithm, in one process:

- ``ms/update``: one :meth:`rl.learner.Learner.update` (critic step; the actor and
  target step every ``policy_delay``) on batches sampled from a replay buffer filled
  by the environments;
- ``env steps/s``: transitions per second of the acting loop alone (actor forward in
  explore mode, decoding, ``uavopt.step``, storing in the buffer) at ``--num-envs``;
- ``train steps/s``: transitions per second of the training loop at one update per
  iteration (what ``uavopt train`` runs with its defaults).

Each rate is the best of 3 windows (benchmarks/_timing.py). torch runs on one CPU
thread (``--threads``). The target is <= 15 ms per update.
"""

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from benchmarks._timing import best_rate  # noqa: E402
from rl.buffer import ReplayBuffer  # noqa: E402
from rl.config import ALGORITHMS  # noqa: E402
from rl.learner import Learner  # noqa: E402
from rl.train import as_tensors, buffer_fields, dims_of, make_env  # noqa: E402
from uavopt.io import format_table  # noqa: E402

TARGET_MS = 15.0


def bench(name: str, seconds: float, num_envs: int, device: str) -> dict[str, object]:
    sc = uavopt.load_scenario("calibrated-v1")
    cfg = ALGORITHMS[name]
    dims = dims_of(sc, cfg)
    learner = Learner(cfg, dims, device, seed=0)
    env = make_env(sc, cfg, num_envs, 0, None)
    buf = ReplayBuffer(50_000, buffer_fields(cfg, dims, sc), device)
    state = {"cur": as_tensors(env.reset(), cfg, torch.device(device))}

    def act_step() -> None:
        cur = state["cur"]
        a = learner.act(cur["obs"], "explore")
        out, r, term, _tr, info = env.step(dims.to_env(a).double().cpu().numpy())
        nxt = as_tensors(info.get("final", out), cfg, torch.device(device))
        tr = {**cur, **{f"next_{k}": v for k, v in nxt.items()}, "action": a}
        tr["reward"] = torch.tensor(np.array(r)[:, 0], dtype=torch.float32, device=device)
        tr["terminated"] = torch.tensor(np.array(term), dtype=torch.float32, device=device)
        buf.add(tr)
        state["cur"] = as_tensors(out, cfg, torch.device(device)) if "final" in info else nxt

    while len(buf) < 2 * cfg.batch_size:
        act_step()

    def update() -> None:
        learner.update(buf.sample(cfg.batch_size, learner.gen))

    def train_iter() -> None:
        act_step()
        update()

    upd = best_rate(update, seconds)
    env_rate = best_rate(act_step, seconds / 2, per_call=num_envs)
    train_rate = best_rate(train_iter, seconds / 2, per_call=num_envs)
    ms = 1e3 / upd
    return {
        "algorithm": name,
        "ms/update": ms,
        "updates/s": upd,
        "env steps/s": env_rate,
        "train steps/s": train_rate,
        "<= 15 ms": "yes" if ms <= TARGET_MS else "no",
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=6.0, help="timing per algorithm and rate")
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--algos", default=",".join(ALGORITHMS), help="comma list")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rows = [bench(a, args.seconds, args.num_envs, args.device) for a in args.algos.split(",")]
    print(
        f"calibrated-v1 (N=3, M=10), batch 256, {args.num_envs} envs, device {args.device}, "
        f"{args.threads} torch thread(s)"
    )
    print(format_table(rows, floatfmt=".4g"))


if __name__ == "__main__":
    main()
