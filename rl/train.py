"""The training loop: batched environments, replay, updates, evaluation, checkpoints.

One iteration steps the ``num_envs`` environments once (``num_envs`` transitions),
stores them and runs ``updates_per_iter`` gradient updates once ``warmup``
transitions of uniform random actions are in the buffer. Every ``eval_every``
transitions the deterministic policy is evaluated on fixed episode seeds with
:func:`uavopt.rollout.run_episode` (the numbers ``uavopt evaluate`` reports).

A checkpoint holds the networks, optimisers, replay buffer, step counters, the
environments' state and every RNG state (the environments' numpy Generator, the
learner's torch.Generator) plus the logs, so a run resumed from its last checkpoint
continues to exactly the numbers of an uninterrupted one. Files under the run folder:

- ``checkpoint.pt`` (atomic), ``policy.pt`` (the last actor, see :mod:`rl.policy`),
  ``best.pt`` (the actor of the best evaluation so far: checkpoint selection by
  evaluation, whose return swings between evaluations; its record names the
  evaluation under ``selected``; report it on other seeds than the evaluation's);
- ``train.csv``: one row per finished training episode (mean over the environments);
- ``eval.csv``: one row per evaluation (mean over the evaluation seeds);
- ``curve.png``: the evaluation return against environment steps.

With ``TrainConfig.tensorboard`` (``uavopt train --tensorboard``; the optional extra
``tensorboard``), TensorBoard events go to ``tb/`` beside the CSV files: ``train/*``
per finished training episode (return, similarity, latency and the losses) and
``eval/*`` per evaluation (every column of ``eval.csv``), at the environment step.

About 520 lines: the training loop, its evaluations and its exact-resume
checkpoints read the same run state.
"""

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavopt import Scenario, policies
from uavopt.env import BatchedEnv
from uavopt.env.actions import FLIGHT_ENCODINGS
from uavopt.env.observe import graph_spec, obs_dim, state_dim
from uavopt.io import note_saved, write_csv

from .buffer import ReplayBuffer
from .config import AlgoConfig, TrainConfig
from .learner import Learner
from .nets import GRAPH_FIELDS, Dims, layout_of, warmup_actions
from .policy import (
    LearnedPolicy,
    atomic_torch_save,
    evaluate_policy,
    save_policy,
    set_shares,
)

__all__ = [
    "HybridEnv",
    "TrainConfig",
    "TrainResult",
    "as_tensors",
    "buffer_fields",
    "dims_of",
    "kmeans_demo",
    "make_env",
    "placement_potential",
    "train",
]

CHECKPOINT_FORMAT = "uavopt-rl-checkpoint-v1"


def kmeans_demo(sc: Scenario, state: Any) -> tuple[Any, np.ndarray]:
    """The k-means hover heuristic's decision and its flight target (the centroid at
    z_min, which the heuristic flies straight to at min(v_max, distance / dt))."""
    cent = policies.kmeans_centroids(state.mt_pos[..., :2], state.uav_pos[..., :2])
    target = np.concatenate([cent, np.full((*cent.shape[:-1], 1), sc.z_min)], axis=-1)
    return policies.kmeans_hover(sc, state), target


#: The demonstrators of ``AlgoConfig.demo``: ``demo(sc, state) -> (Decision, flight
#: target (..., N, 3) [m] or None)``.
DEMONSTRATORS = {"kmeans": kmeans_demo}


@dataclass
class TrainResult:
    """Where a run wrote its files and its last evaluation (means over seeds)."""

    out: Path
    policy: Path
    final_eval: dict[str, float]
    env_steps: int
    updates: int
    wall_s: float


class HybridEnv(BatchedEnv):
    """:class:`BatchedEnv` whose shares come from ``solvers.allocate(method="kkt")``
    (or are equal, ``allocation="equal"``): the raw actions set flight, offloading
    and migration only; with ``allocation="slot"`` they set the flight only, and
    ``solvers.solve_slot`` the rest (:func:`rl.policy.set_shares`)."""

    allocation = "kkt"

    def decode(self, actions: Any) -> Any:
        return set_shares(self.allocation, self.scenario, self.state, super().decode(actions))


def placement_potential(sc: Scenario, state: Any) -> np.ndarray:
    """``(...,)`` δ̄(s): the mean over MTs of the similarity of each MT's best
    covering UAV (0 for an MT no UAV covers) at the state's positions — δ(t) of the
    slot if every task were offloaded there (SPEC §5). The shaping potential of
    ``AlgoConfig.shaping``; numpy."""
    from uavopt import abg_similarity, channel_state

    ch = channel_state(sc, state.uav_pos, state.mt_pos)
    best = np.where(ch.cover, abg_similarity(sc, ch.sinr), 0.0).max(axis=-2)
    return best.mean(axis=-1)


def dims_of(sc: Scenario, cfg: AlgoConfig) -> Dims:
    """The network sizes of a scenario for an algorithm."""
    geometry = (
        float(sc.area_side),
        float(sc.z_min),
        float(sc.z_max),
        float(sc.v_max * sc.dt),
        float(sc.r_u2m),
        float(FLIGHT_ENCODINGS.index(cfg.flight)),
    )
    return Dims(sc.n_uav, sc.n_mt, obs_dim(sc), state_dim(sc), cfg.allocation is not None, geometry)


def make_env(
    sc: Scenario, cfg: AlgoConfig, num_envs: int, seed: int, horizon: int | None
) -> BatchedEnv:
    """The (numpy) training environments of an algorithm."""
    cls = HybridEnv if cfg.allocation is not None else BatchedEnv
    layout = layout_of(sc.n_uav, sc.n_mt, cfg)
    env = cls(sc, num_envs=num_envs, seed=seed, horizon=horizon, layout=layout)
    if cfg.allocation is not None:
        env.allocation = cfg.allocation
    return env


def buffer_fields(
    cfg: AlgoConfig, dims: Dims, sc: Scenario
) -> dict[str, tuple[tuple[int, ...], Any]]:
    """The replay buffer's fields of an algorithm: name -> (shape per transition,
    dtype) (observations, the graph's fields for HAN learners, actions, rewards...)."""
    n, m = dims.n_uav, dims.n_mt
    f32 = torch.float32
    per: dict[str, tuple[tuple[int, ...], Any]] = {"obs": ((n, dims.obs_dim), f32)}
    if cfg.encoder == "han":
        kinds = {"float": f32, "bool": torch.bool}
        spec = graph_spec(n, m)
        per.update({k: (spec[k][0], kinds[spec[k][1]]) for k in GRAPH_FIELDS})
        if cfg.han_skip:
            per["state"] = ((dims.state_dim,), f32)
    else:
        per["state"] = ((dims.state_dim,), f32)
    out = dict(per)
    out.update({f"next_{k}": v for k, v in per.items()})
    out["action"] = ((n, dims.act_dim), f32)
    if cfg.demo is not None:
        out["demo"] = ((), f32)  # 1 where "expert" holds the demonstrator's label
        out["expert"] = ((n, dims.act_dim), f32)  # the demonstrator's action (rl.nets.bc_loss)
    out["reward"] = ((), f32)
    out["terminated"] = ((), f32)
    if cfg.n_step > 1:
        out["discount"] = ((), f32)  # γ^k (0 after a termination) of the bootstrap
        if cfg.reward_head:
            out["reward1"] = ((), f32)  # the first slot's reward, r̂'s target
    return out


class NStepWindow:
    """The last ``n`` one-step transitions of ``B`` synchronous environments, turned
    into ``n``-step ones (:attr:`rl.config.AlgoConfig.n_step`).

    :meth:`push` takes one batched transition (the buffer's fields without
    ``discount``) and returns the ``n``-step transitions that are complete: the
    oldest one once ``n`` are held, and all held ones at the episode's end (each
    then shorter, bootstrapping from the final observation). Each carries the
    first transition's observation and action, ``reward = Σ_k γ^k r_k`` (a
    termination stops the sum), the last one's ``next_*`` fields and ``discount =
    γ^k`` of the bootstrap (0 after a termination); with ``reward1`` also the first
    slot's reward as ``reward1`` (the target of a critic's reward head).
    """

    def __init__(self, n: int, gamma: float, reward1: bool = False) -> None:
        self.n, self.gamma, self.reward1 = int(n), float(gamma), reward1
        self.held: list[dict[str, torch.Tensor]] = []

    def push(self, trans: dict[str, torch.Tensor], end: bool) -> list[dict[str, torch.Tensor]]:
        self.held.append(trans)
        out = []
        while self.held and (end or len(self.held) == self.n):
            out.append(self._emit())
            self.held.pop(0)
        return out

    def _emit(self) -> dict[str, torch.Tensor]:
        first, last = self.held[0], self.held[-1]
        ret = torch.zeros_like(first["reward"])
        disc = torch.ones_like(first["reward"])
        for t in self.held:
            ret = ret + disc * t["reward"]
            disc = disc * self.gamma * (1.0 - t["terminated"])
        out = {k: v for k, v in first.items() if not k.startswith("next_")}
        out.update({k: v for k, v in last.items() if k.startswith("next_")})
        out["reward"], out["discount"] = ret, disc
        if self.reward1:
            out["reward1"] = first["reward"]
        out["terminated"] = 1.0 - (disc > 0).to(disc.dtype)
        return out


def as_tensors(o: Any, cfg: AlgoConfig, device: torch.device) -> dict[str, torch.Tensor]:
    """The buffer's fields of one environment output (numpy) as tensors."""

    def t(x: Any) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(x))
        return x.to(device, torch.float32 if x.is_floating_point() else x.dtype)

    d = {"obs": t(o.obs)}
    if cfg.encoder == "han":
        d.update({k: t(getattr(o.graph, k)) for k in GRAPH_FIELDS})
        if cfg.han_skip:
            d["state"] = t(o.state)
    else:
        d["state"] = t(o.state)
    return d


def _plot_curve(path: Path, rows: list[dict[str, Any]], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    ax.plot([r["env_steps"] for r in rows], [r["return"] for r in rows], "o-", ms=3)
    ax.set(xlabel="environment steps (transitions)", ylabel="evaluation return Σ r(t)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _mean_rows(rows: list[dict[str, float]], keys: list[str]) -> dict[str, float]:
    return {k: float(np.mean([r[k] for r in rows])) for k in keys}


EVAL_KEYS = ["return", "latency", "energy", "similarity", "sem_ok", "violations"]
#: Loss columns of train.csv (NaN before the first update or where an algorithm has
#: none, e.g. ``alpha`` outside SAC).
LOSS_KEYS = ["critic_loss", "q", "actor_loss", "alpha", "bc_loss"]


def _tensorboard_writer(out: Path) -> Any:
    """A SummaryWriter on ``out/tb``; a clear error when TensorBoard is missing."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as exc:
        raise ValueError(
            "--tensorboard needs the tensorboard package: pip install -e '.[tensorboard]' "
            "(or leave the flag out: eval.csv and train.csv hold the same numbers)"
        ) from exc
    return SummaryWriter(str(out / "tb"))


def train(
    cfg: AlgoConfig,
    sc: Scenario,
    seed: int,
    tcfg: TrainConfig,
    out: str | Path,
    resume: bool = True,
    progress: bool = True,
    meta: dict[str, Any] | None = None,
    stop_after: int | None = None,
) -> TrainResult:
    """Train ``cfg`` on ``sc`` with ``seed``; files go to ``out`` (the run folder).

    Args:
        resume: continue from ``out/checkpoint.pt`` when it exists (its algorithm,
            scenario, seed and training settings other than ``steps`` must match).
        progress: a tqdm bar with the live training and evaluation return.
        meta: extra entries for the saved policy's record (e.g. the command).
        stop_after: stop (after a checkpoint) once this many transitions are done,
            as if killed there; for tests of resumption.

    Returns:
        A :class:`TrainResult`.
    """
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if tcfg.threads:
        torch.set_num_threads(tcfg.threads)
    device = torch.device(tcfg.device)
    dims = dims_of(sc, cfg)
    env = make_env(sc, cfg, tcfg.num_envs, seed, tcfg.horizon)
    learner = Learner(cfg, dims, device, seed)
    buffer = ReplayBuffer(
        min(cfg.buffer_size, max(tcfg.steps, tcfg.num_envs)), buffer_fields(cfg, dims, sc), device
    )
    identity = {
        "algo": cfg.to_dict(),
        "scenario": sc.to_dict(),
        "seed": int(seed),
        "train": {
            k: v
            for k, v in dataclasses.asdict(tcfg).items()
            if k not in ("steps", "device", "threads", "tensorboard")
        },
    }
    b = tcfg.num_envs
    demo_rows = max(1, round(cfg.demo_fraction * b))
    total_iters = math.ceil(tcfg.steps / b)
    it, wall, train_rows, eval_rows = 0, 0.0, [], []
    ep_ret = np.zeros(b)
    ep_sim = np.zeros(b)
    ep_lat = np.zeros(b)
    last_loss: dict[str, float] = {}
    ckpt = out / "checkpoint.pt"
    window = NStepWindow(cfg.n_step, cfg.gamma, cfg.reward_head) if cfg.n_step > 1 else None
    if resume and ckpt.exists():
        try:
            s = torch.load(ckpt, map_location=device, weights_only=False)
        except Exception as exc:  # truncated or overwritten: torch raises many kinds
            raise ValueError(
                f"{ckpt} cannot be read ({type(exc).__name__}); rerun with --fresh (or "
                "delete it) to start this run again, or use another --out"
            ) from None
        if not isinstance(s, dict) or s.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{ckpt} is not a {CHECKPOINT_FORMAT} file")
        stored = s["identity"]
        # a checkpoint written before a field existed resumes when the run uses
        # that field's default
        defaults = {f.name: f.default for f in dataclasses.fields(AlgoConfig)}
        added = {k: defaults[k] for k in identity["algo"] if k not in stored["algo"]}
        stored = {**stored, "algo": {**added, **stored["algo"]}}
        if stored != json.loads(json.dumps(identity)):
            raise ValueError(
                f"{ckpt} belongs to another run (algorithm, scenario, seed or training "
                "settings differ); use another --out or delete it"
            )
        learner.load_state_dict(s["learner"])
        buffer.load_state_dict(s["buffer"])
        obs_out = env.load_state_dict(s["env"])
        it, wall = s["iteration"], s["wall_s"]
        ep_ret, ep_sim, ep_lat = s["episode"]
        train_rows, eval_rows = s["train_rows"], s["eval_rows"]
        last_loss = s["last_loss"]
        if window is not None:
            window.held = s.get("n_step_window", [])
    else:
        obs_out = env.reset()

    def checkpoint() -> None:
        atomic_torch_save(
            {
                "format": CHECKPOINT_FORMAT,
                "identity": json.loads(json.dumps(identity)),
                "learner": learner.state_dict(),
                "buffer": buffer.state_dict(),
                "env": env.state_dict(),
                "iteration": it,
                "wall_s": wall + time.perf_counter() - t0,
                "episode": (ep_ret, ep_sim, ep_lat),
                "train_rows": train_rows,
                "eval_rows": eval_rows,
                "last_loss": last_loss,
                **({"n_step_window": window.held} if window is not None else {}),
            },
            ckpt,
        )
        note_saved("checkpoint", ckpt, f"a checkpoint at {it * b} transitions")

    def record(**extra: Any) -> dict[str, Any]:
        return {
            "algo": cfg.name,
            "preset": cfg.preset,
            "scenario": sc.name,
            "seed": int(seed),
            "env_steps": it * b,
            "updates": learner.updates,
            "wall_s": round(wall + time.perf_counter() - t0, 1),
            "train": dataclasses.asdict(tcfg),
            **(meta or {}),
            **extra,
        }

    def evaluate_now() -> None:
        pol = LearnedPolicy(learner.actor, cfg, dims, device)
        rows = evaluate_policy(sc, pol, list(tcfg.eval_seeds), tcfg.eval_horizon)
        learner.actor.train()
        best_before = max((r["return"] for r in eval_rows), default=-math.inf)
        eval_rows.append(
            {
                "iteration": it,
                "env_steps": it * b,
                "updates": learner.updates,
                "wall_s": round(wall + time.perf_counter() - t0, 3),
                **_mean_rows(rows, EVAL_KEYS),
            }
        )
        write_csv(out / "eval.csv", eval_rows)
        if eval_rows[-1]["return"] > best_before:
            # checkpoint selection by evaluation: the actor of the best evaluation
            selected = {k: eval_rows[-1][k] for k in ("env_steps", "return")}
            selected["eval_seeds"] = list(tcfg.eval_seeds)
            save_policy(out / "best.pt", learner.actor, cfg, dims, record(selected=selected))

    writer = _tensorboard_writer(out) if tcfg.tensorboard else None

    t0 = time.perf_counter()
    bar = tqdm(
        total=total_iters * b, initial=it * b, disable=not progress, unit="step", desc=cfg.name
    )
    eval_every_it = max(1, tcfg.eval_every // b)
    ckpt_every_it = max(1, tcfg.checkpoint_every // b)
    stop_it = total_iters if stop_after is None else min(total_iters, math.ceil(stop_after / b))
    cur = as_tensors(obs_out, cfg, device)
    phi = cfg.shaping * placement_potential(sc, env.state) if cfg.shaping else 0.0
    while it < stop_it:
        if it * b < tcfg.warmup:
            action = warmup_actions(cfg, dims, b, learner.gen)
        else:
            action = learner.act(cur["obs"], "explore")
        labelled = cfg.demo is not None and it * b < cfg.demo_steps
        if labelled:
            # the demonstrator's action at every environment's state (DAgger labels:
            # the learner's own states too); the first demo_rows environments execute it
            expert = env.encode(*DEMONSTRATORS[cfg.demo](sc, env.state))[..., : dims.act_dim]
            expert = torch.as_tensor(expert, dtype=action.dtype, device=device)
            action[:demo_rows] = expert[:demo_rows]
        raw = dims.to_env(action).double().cpu().numpy()
        nxt_out, reward, terminated, _truncated, info = env.step(raw)
        learn_reward = np.asarray(reward)[:, 0]
        if cfg.shaping:
            # potential-based shaping of what the learner sees (not of what is reported)
            phi_next = cfg.shaping * placement_potential(sc, info.get("final_state", env.state))
            learn_reward = learn_reward + cfg.gamma * phi_next - phi
            phi = phi_next
        final = info.get("final", nxt_out)
        nxt = as_tensors(final, cfg, device)
        trans = {**cur, **{f"next_{k}": v for k, v in nxt.items()}}
        trans["action"] = action
        if cfg.demo is not None:
            trans["demo"] = torch.full((b,), float(labelled), device=device)
            trans["expert"] = expert if labelled else torch.zeros_like(action)
        trans["reward"] = torch.tensor(learn_reward, dtype=torch.float32, device=device)
        trans["terminated"] = torch.as_tensor(
            np.asarray(terminated), dtype=torch.float32, device=device
        )
        if window is None:
            buffer.add(trans)
        else:
            for t in window.push(trans, end="final" in info):
                buffer.add(t)
        m = info["metrics"]
        ep_ret += np.asarray(reward)[:, 0]
        ep_sim += np.asarray(m.similarity)
        ep_lat += np.asarray(m.latency).mean(-1)
        cur = as_tensors(nxt_out, cfg, device) if "final" in info else nxt
        if cfg.shaping and "final" in info:
            phi = cfg.shaping * placement_potential(sc, env.state)
        it += 1
        if (it * b >= tcfg.warmup) and len(buffer) >= cfg.batch_size:
            while learner.cloned < cfg.bc_pretrain:  # the behaviour-cloning warm start
                last_loss["bc_loss"] = float(
                    learner.clone_step(buffer.sample(cfg.batch_size, learner.gen))
                )
            for _ in range(tcfg.updates_per_iter):
                losses = learner.update(buffer.sample(cfg.batch_size, learner.gen))
            if it % 50 == 0 or "final" in info:
                last_loss = {k: float(v) for k, v in losses.items()}
        if "final" in info:
            horizon = env.horizon
            row = {
                "iteration": it,
                "env_steps": it * b,
                "updates": learner.updates,
                "wall_s": round(wall + time.perf_counter() - t0, 3),
                "return": float(ep_ret.mean()),
                "similarity": float(ep_sim.mean() / horizon),
                "latency": float(ep_lat.mean() / horizon),
                **{k: last_loss.get(k, float("nan")) for k in LOSS_KEYS},
            }
            train_rows.append(row)
            if writer is not None:
                for key in ("return", "similarity", "latency", *LOSS_KEYS):
                    writer.add_scalar(f"train/{key}", row[key], row["env_steps"])
            ep_ret, ep_sim, ep_lat = np.zeros(b), np.zeros(b), np.zeros(b)
            bar.set_postfix(
                ret=f"{row['return']:.2f}",
                evalret=f"{eval_rows[-1]['return']:.2f}" if eval_rows else "-",
            )
        if it % eval_every_it == 0 or it == total_iters:
            evaluate_now()
            if writer is not None:
                for key in EVAL_KEYS:
                    writer.add_scalar(f"eval/{key}", eval_rows[-1][key], it * b)
                writer.flush()
            bar.set_postfix(evalret=f"{eval_rows[-1]['return']:.2f}")
        if it % ckpt_every_it == 0 or it == stop_it:
            if train_rows:
                write_csv(out / "train.csv", train_rows)
            checkpoint()
        bar.update(b)
    bar.close()
    if writer is not None:
        writer.close()
    wall_total = wall + time.perf_counter() - t0
    policy = out / "policy.pt"
    save_policy(policy, learner.actor, cfg, dims, record())
    if eval_rows:
        _plot_curve(out / "curve.png", eval_rows, f"{cfg.name}, {sc.name}, seed {seed}")
    final = {k: eval_rows[-1][k] for k in EVAL_KEYS} if eval_rows else {}
    return TrainResult(out, policy, final, it * b, learner.updates, wall_total)
