"""Can a learner's actor represent the k-means heuristic? Behaviour cloning, measured.

    python benchmarks/rl_clone_check.py --algo han-matd3 [--set han_skip=false] [--rounds 4]

Rolls the k-means hover heuristic (:func:`rl.train.kmeans_demo`: its decision and its
flight target, written as actions by :func:`uavopt.env.encode_decision`) in 16
environments for 200 slots, clones it into a fresh actor of ``--algo`` under the
preset (``--updates`` behaviour-cloning steps of :func:`rl.nets.bc_loss`, batch 256),
then runs ``--rounds - 1`` DAgger rounds (half the environments run the clone, every
state is labelled with the heuristic's action, the clone is trained on everything so
far). After each round the clone is evaluated on the episode seeds 1000-1001, alone
and mixed with the heuristic (the clone's flight with the heuristic's offloading, and
the other way round), every decision's shares by the exact KKT allocation.

A clone far below the heuristic when it only has to copy the offloading says that
the actor cannot represent per-MT decisions (the HAN ego-graph embedding without
``han_skip``); far below when it copies the flight, that a decentralised actor
imitates the heuristic's placement only roughly from what it observes.
"""

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from rl.cli import config_item  # noqa: E402  (the parsing of uavopt train --algo-set)
from rl.config import DEFAULT_PRESET, PRESETS, get_config  # noqa: E402
from rl.learner import Learner  # noqa: E402
from rl.nets import squash  # noqa: E402
from rl.policy import LearnedPolicy, allocate_shares, evaluate_policy  # noqa: E402
from rl.train import as_tensors, dims_of, kmeans_demo, make_env  # noqa: E402
from uavopt.types import Decision  # noqa: E402

KEYS = ("return", "similarity", "sem_ok", "latency")


def _mixed(pol: LearnedPolicy, flight: str, offload: str):
    def policy(sc, st):
        a, k = pol(sc, st), uavopt.policies.kmeans_hover(sc, st)
        f = a if flight == "clone" else k
        o = a if offload == "clone" else k
        d = Decision(o.offload, o.migrate, o.bw, o.bw_mig, o.cpu, f.speed, f.heading, f.pitch)
        return allocate_shares(sc, st, d)

    return policy


def _summary(sc, policy, seeds) -> str:
    rows = evaluate_policy(sc, policy, seeds)
    return ", ".join(f"{k} {np.mean([r[k] for r in rows]):.3f}" for k in KEYS)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algo", default="han-matd3")
    p.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET)
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="as uavopt train --algo-set"
    )
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--updates", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(1)
    sc = uavopt.load_scenario("calibrated-v1")
    overrides = dict(config_item(item) for item in args.set)
    cfg = get_config(args.algo, args.preset, **overrides)
    if cfg.allocation is None:  # clone flight, offloading and migration; KKT shares
        cfg = get_config(args.algo, args.preset, **overrides, allocation="kkt")
    dims = dims_of(sc, cfg)
    env = make_env(sc, cfg, 16, args.seed, None)
    out = env.reset()
    learner = Learner(cfg, dims, seed=args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    obs, labels = [], []
    seeds = [1000, 1001]
    print(f"{cfg.name} ({cfg.preset}; flight {cfg.flight}, han_skip {cfg.han_skip})")
    print(f"k-means heuristic: {_summary(sc, uavopt.policies.kmeans_hover, seeds)}")
    for rnd in range(args.rounds):
        for _ in range(200):
            label = env.encode(*kmeans_demo(sc, env.state))
            o = as_tensors(out, cfg, "cpu")["obs"]
            obs.append(o)
            labels.append(torch.as_tensor(label[..., : dims.act_dim], dtype=torch.float32))
            act = label
            if rnd > 0:  # DAgger: half the environments run the clone
                with torch.no_grad():
                    a, _ = squash(cfg, dims, learner.actor(o), "explore", gen)
                act = dims.to_env(a).double().numpy()
                act[:8] = label[:8]
            out = env.step(act)[0]
        o_all, l_all = torch.cat(obs), torch.cat(labels)
        flags = torch.ones(len(o_all))
        for _ in range(args.updates):
            idx = torch.randint(len(o_all), (256,), generator=gen)
            loss = learner.clone_step({"obs": o_all[idx], "expert": l_all[idx], "demo": flags[idx]})
        pol = LearnedPolicy(learner.actor, cfg, dims)
        print(f"round {rnd}: {len(o_all)} labelled states, BC loss {float(loss):.3f}")
        print(f"  clone:                            {_summary(sc, pol, seeds)}")
        pol.reset()
        print(
            "  clone flight, heuristic offload: ",
            _summary(sc, _mixed(pol, "clone", "kmeans"), seeds),
        )
        pol.reset()
        print(
            "  heuristic flight, clone offload: ",
            _summary(sc, _mixed(pol, "kmeans", "clone"), seeds),
        )


if __name__ == "__main__":
    main()
