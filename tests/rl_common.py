"""Shared pieces of the learner tests (tests/test_rl_*.py): the scenario, the
registered names, tiny network sizes and random inputs."""

import csv
from pathlib import Path

import numpy as np
import torch

import uavopt
from rl.config import ALGORITHMS, AlgoConfig, TrainConfig, get_config
from rl.nets import GRAPH_FIELDS
from rl.train import dims_of
from uavopt.channel import channel_state
from uavopt.env.observe import build_graph, global_state, observe

SC = uavopt.load_scenario("calibrated-v1")
NAMES = sorted(ALGORITHMS)
TINY = dict(batch_size=16, hidden=32, han_dim=16, han_heads=2)


def tiny(name: str, **kw) -> AlgoConfig:
    return get_config(name, **{**TINY, **kw})


def inputs(batch: tuple[int, ...], seed: int = 0) -> dict[str, torch.Tensor]:
    """Observations, global state and graph of random reset states, batch ``batch``."""
    rng = np.random.default_rng(seed)
    st = uavopt.reset(SC, rng, batch)
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    vel = rng.uniform(-SC.v_max, SC.v_max, st.uav_pos.shape)
    g = build_graph(SC, st, ch, vel)

    def t(x):
        x = torch.as_tensor(np.asarray(x))
        return x.float() if x.is_floating_point() else x

    out = {"obs": t(observe(SC, st, ch, vel)), "state": t(global_state(SC, st, ch, vel))}
    out.update({k: t(getattr(g, k)) for k in GRAPH_FIELDS})
    return out


#: a tiny training run: 48 transitions, 4 environments, one 3-slot evaluation
TC = TrainConfig(
    steps=48,
    num_envs=4,
    warmup=16,
    eval_every=48,
    eval_seeds=(0,),
    eval_horizon=3,
    horizon=6,
    checkpoint_every=1000,
)


def random_batch(cfg: AlgoConfig, n: int, seed: int) -> dict[str, torch.Tensor]:
    dims = dims_of(SC, cfg)
    cur, nxt = inputs((n,), seed), inputs((n,), seed + 100)
    fields = ("obs", *(GRAPH_FIELDS if cfg.networks.encoder == "han" else ()), "state")
    g = torch.Generator().manual_seed(seed)
    b = {k: cur[k] for k in fields} | {f"next_{k}": nxt[k] for k in fields}
    b["action"] = torch.rand((n, SC.n_uav, dims.act_dim), generator=g) * 2 - 1
    b["reward"] = torch.randn((n,), generator=g)
    b["terminated"] = (torch.rand((n,), generator=g) < 0.2).float()
    if cfg.demos.demo is not None:
        b["demo"] = (torch.rand((n,), generator=g) < 0.5).float()
        b["expert"] = torch.rand((n, SC.n_uav, dims.act_dim), generator=g) * 2 - 1
    return b


def rows(path: Path) -> list[dict[str, str]]:
    """A run's CSV (``train.csv``, ``eval.csv``) without its wall-time column, for
    comparing two runs' numbers."""
    with open(path) as f:
        out = list(csv.DictReader(f))
    for r in out:
        r.pop("wall_s")
    return out


def weights(path: Path) -> dict[str, torch.Tensor]:
    """The actor's weights of a saved policy or checkpoint."""
    return torch.load(path, weights_only=True)["actor"]
