"""MAPPO from TorchRL, a library nobody here wrote, trained on the PettingZoo
environment and scored by the toolbox's own commands beside its learners.

    pip install -e ".[torchrl]"
    python benchmarks/torchrl_mappo.py --frames 300000 --out benchmarks/results/torchrl-mappo
    uavopt evaluate --policy benchmarks.torchrl_mappo:policy --seeds 5000-5019 --out results/
    uavopt compare --methods kmeans-high,mpc,benchmarks.torchrl_mappo:policy --seeds 5000-5004

Training is TorchRL's multi-agent PPO recipe (its MAPPO tutorial): the environment
:class:`uavopt.env.UavSemComEnv` through ``torchrl.envs.PettingZooWrapper`` (``--envs``
copies stepped in series), a ``MultiAgentMLP`` actor with one set of parameters for
all UAVs (a tanh-squashed Gaussian over each UAV's action in [-1, 1]), a centralised
``MultiAgentMLP`` critic over every UAV's observation, GAE and ``ClipPPOLoss``; its
hyper-parameters are the flags below, TorchRL's tutorial values except γ (the
scenario learners' 0.99 per slot) and the episode length (``--horizon``). Nothing of
``uavopt``'s learners is used: the environment and its reward are the only link.

``--out`` receives ``actor.pt`` (the actor's weights and the settings that rebuild it),
``train.csv`` (per collection: frames, wall time, mean reward per slot) and
``record.json``. :func:`policy` (``benchmarks.torchrl_mappo:policy``, a factory every
``uavopt`` command takes) loads ``actor.pt`` from ``$UAVOPT_TORCHRL_POLICY`` or the
default ``benchmarks/results/torchrl-mappo/`` and plays the actor's deterministic
action (tanh of the Gaussian's mean) through :class:`uavopt.env.AgentPolicy`; the
weights' file is part of every cached result's key (:data:`UAVOPT_KEY_FILES`).
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFAULT_DIR = ROOT / "benchmarks" / "results" / "torchrl-mappo"


def _actor_file() -> Path:
    return Path(os.environ.get("UAVOPT_TORCHRL_POLICY", DEFAULT_DIR)) / "actor.pt"


#: files whose bytes key the cached results of :func:`policy` (uavopt.cache)
UAVOPT_KEY_FILES = [_actor_file()]


def _actor_net(obs_dim: int, act_dim: int, n_agents: int, hidden: int, depth: int) -> Any:
    import torch
    from torchrl.modules import MultiAgentMLP

    return MultiAgentMLP(
        n_agent_inputs=obs_dim,
        n_agent_outputs=2 * act_dim,
        n_agents=n_agents,
        centralised=False,
        share_params=True,
        depth=depth,
        num_cells=hidden,
        activation_class=torch.nn.Tanh,
    )


def policy() -> Any:
    """The trained actor as a :data:`uavopt.policies.Policy` (deterministic: the
    tanh of the Gaussian's mean), from :data:`UAVOPT_KEY_FILES`' ``actor.pt``.

    Raises:
        FileNotFoundError: no ``actor.pt`` there (train first).
    """
    import numpy as np
    import torch

    from uavopt.env import AgentPolicy

    path = _actor_file()
    if not path.is_file():
        raise FileNotFoundError(
            f"no {path}: train with python benchmarks/torchrl_mappo.py --out {path.parent}"
        )
    blob = torch.load(path, map_location="cpu", weights_only=True)
    s = blob["settings"]
    net = _actor_net(s["obs_dim"], s["act_dim"], s["n_agents"], s["hidden"], s["depth"])
    net.load_state_dict(blob["actor"])
    net.eval()
    agents = [f"uav_{i}" for i in range(s["n_agents"])]

    def act(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        x = torch.as_tensor(np.stack([obs[a] for a in agents]), dtype=torch.float32)
        with torch.no_grad():
            loc = net(x[None])[0, :, : s["act_dim"]]
        a = torch.tanh(loc).double().numpy()
        return {name: a[i] for i, name in enumerate(agents)}

    out = AgentPolicy(act)

    def check(sc: Any) -> None:
        if (sc.n_uav, sc.n_mt) != (s["n_agents"], s["n_mt"]):
            raise ValueError(
                f"the TorchRL actor acts for N = {s['n_agents']}, M = {s['n_mt']}; the "
                f"scenario has N = {sc.n_uav}, M = {sc.n_mt}"
            )

    out.check = check
    return out


def train(a: argparse.Namespace) -> dict[str, Any]:
    import torch
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.envs import SerialEnv
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    import uavopt
    from uavopt.env import UavSemComEnv
    from uavopt.io import atomic_write_text, write_csv

    torch.manual_seed(a.seed)  # TorchRL's modules draw from torch's global generator
    torch.set_num_threads(a.threads)
    sc = uavopt.load_scenario(a.scenario)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)

    def make(i: int) -> Any:
        env = UavSemComEnv(sc, horizon=a.horizon)
        return PettingZooWrapper(env, use_mask=False, categorical_actions=False,
                                 done_on_any=False, seed=a.seed * 1000 + i)  # fmt: skip

    env = SerialEnv(a.envs, [lambda i=i: make(i) for i in range(a.envs)])
    spec = env.full_action_spec["uav", "action"]
    n_agents, act_dim = spec.shape[-2], spec.shape[-1]
    obs_dim = env.observation_spec["uav", "observation"].shape[-1]
    net = _actor_net(obs_dim, act_dim, n_agents, a.hidden, a.depth)
    module = TensorDictModule(
        torch.nn.Sequential(net, NormalParamExtractor()),
        in_keys=[("uav", "observation")],
        out_keys=[("uav", "loc"), ("uav", "scale")],
    )
    actor = ProbabilisticActor(
        module,
        spec=env.full_action_spec["uav", "action"],
        in_keys=[("uav", "loc"), ("uav", "scale")],
        out_keys=[("uav", "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
    )
    critic = TensorDictModule(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=1,
            n_agents=n_agents,
            centralised=True,
            share_params=True,
            depth=a.depth,
            num_cells=a.hidden,
            activation_class=torch.nn.Tanh,
        ),
        in_keys=[("uav", "observation")],
        out_keys=[("uav", "state_value")],
    )
    collector = Collector(
        env, actor, frames_per_batch=a.frames_per_batch, total_frames=a.frames, device="cpu"
    )
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(a.frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=a.minibatch,
    )
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=a.clip,
                       entropy_coeff=a.entropy, normalize_advantage=False)  # fmt: skip
    loss.set_keys(reward=("uav", "reward"), action=("uav", "action"),
                  value=("uav", "state_value"), done=("uav", "done"),
                  terminated=("uav", "terminated"))  # fmt: skip
    loss.make_value_estimator(ValueEstimators.GAE, gamma=a.gamma, lmbda=a.lmbda)
    optim = torch.optim.Adam(loss.parameters(), a.lr)
    rows: list[dict[str, Any]] = []
    start, frames = time.perf_counter(), 0
    for data in collector:
        # the team's done flags on every agent, as the loss reads them per agent
        for key in ("done", "terminated"):
            flag = data.get(("next", key))
            data.set(("next", "uav", key), flag.unsqueeze(-1).expand(
                data.get_item_shape(("next", "uav", "reward"))))  # fmt: skip
        with torch.no_grad():
            loss.value_estimator(data, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)  # fmt: skip
        buffer.extend(data.reshape(-1))
        for _ in range(a.epochs):
            for _ in range(a.frames_per_batch // a.minibatch):
                part = loss(buffer.sample())
                total = part["loss_objective"] + part["loss_critic"] + part["loss_entropy"]
                optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), a.max_grad_norm)
                optim.step()
        collector.update_policy_weights_()
        frames += data.numel()
        reward = float(data.get(("next", "uav", "reward")).mean())
        rows.append({"frames": frames, "wall_s": round(time.perf_counter() - start, 2),
                     "reward_per_slot": reward})  # fmt: skip
        if not a.quiet:
            print(f"{frames:>8} frames  {rows[-1]['wall_s']:8.1f} s  reward/slot {reward:8.3f}")
    collector.shutdown()
    settings = {"obs_dim": obs_dim, "act_dim": act_dim, "n_agents": n_agents,
                "n_mt": sc.n_mt, "hidden": a.hidden, "depth": a.depth}  # fmt: skip
    tmp = out / "actor.pt.tmp"
    torch.save({"actor": net.state_dict(), "settings": settings}, tmp)
    os.replace(tmp, out / "actor.pt")
    write_csv(out / "train.csv", rows)
    record = {
        "library": "torchrl",
        "algo": "mappo",
        "heuristic_prior": False,
        "scenario": sc.name,
        "seed": a.seed,
        "frames": frames,
        "wall_s": rows[-1]["wall_s"] if rows else 0.0,
        "settings": {k: v for k, v in vars(a).items() if k not in ("quiet",)},
    }
    atomic_write_text(out / "record.json", json.dumps(record, indent=2) + "\n")
    print(f"wrote {out / 'actor.pt'}, train.csv and record.json ({frames} frames)")
    return record


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="calibrated-v1")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=300_000, help="environment slots in total")
    p.add_argument("--frames-per-batch", type=int, default=6_000, help="slots per collection")
    p.add_argument("--envs", type=int, default=8, help="environments stepped in series")
    p.add_argument("--horizon", type=int, default=50, help="slots per training episode")
    p.add_argument("--epochs", type=int, default=10, help="passes over each collection")
    p.add_argument("--minibatch", type=int, default=400)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--clip", type=float, default=0.2)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--lmbda", type=float, default=0.9)
    p.add_argument("--entropy", type=float, default=1e-4)
    p.add_argument("--max-grad-norm", type=float, default=1.0)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--depth", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=str(DEFAULT_DIR))
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    for key in ("frames", "frames_per_batch", "envs", "horizon", "epochs", "minibatch"):
        if getattr(a, key) < 1:
            p.error(f"--{key.replace('_', '-')} must be >= 1, got {getattr(a, key)}")
    if a.frames_per_batch % a.envs:
        p.error(
            f"--frames-per-batch ({a.frames_per_batch}) must be a multiple of --envs ({a.envs})"
        )
    try:
        import torchrl  # noqa: F401
    except ImportError:
        p.error('TorchRL is not installed: pip install -e ".[torchrl]"')
    train(a)


if __name__ == "__main__":
    main()
