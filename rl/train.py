"""The training loop: batched environments, replay, updates, evaluation, checkpoints.

One iteration steps the ``num_envs`` environments once (``num_envs`` transitions),
stores them and runs ``updates_per_iter`` gradient updates once ``warmup``
transitions of uniform random actions are in the buffer. Every ``eval_every``
transitions the deterministic policy is evaluated on fixed episode seeds with
:func:`uavopt.rollout.run_episode` (the numbers ``uavopt evaluate`` reports).

:class:`Trainer` is the run; :func:`train` builds and runs one. A checkpoint
(:mod:`rl.checkpoint`) holds the networks, optimisers, replay buffer, step counters,
the environments' state and every RNG state (the environments' numpy Generator, the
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

About 560 lines: the environment and buffer set-up of an algorithm, then the
:class:`Trainer`, whose steps read one run state.
"""

import dataclasses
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
from uavopt.env.observe import graph_spec, obs_dim, padded_state_dim, state_dim
from uavopt.io import save_figure, write_csv
from uavopt.randomize import ScenarioRanges

from .buffer import ReplayBuffer
from .checkpoint import load_checkpoint, run_identity, save_checkpoint
from .config import AlgoConfig, ConfigError, TrainConfig
from .learner import Learner
from .nets import GRAPH_FIELDS, Dims, layout_of, warmup_actions
from .policy import (
    LearnedPolicy,
    evaluate_policy,
    save_policy,
    set_shares,
)

__all__ = [
    "HybridEnv",
    "TrainConfig",
    "TrainResult",
    "Trainer",
    "as_tensors",
    "buffer_fields",
    "demo_altitude",
    "dims_of",
    "kmeans_demo",
    "make_env",
    "placement_potential",
    "train",
]


def kmeans_demo(sc: Scenario, state: Any, altitude: float | None = None) -> tuple[Any, np.ndarray]:
    """The k-means hover heuristic's decision and its flight target (the centroid at
    ``altitude`` [m], default z_min, which the heuristic flies straight to at
    min(v_max, distance / dt))."""
    return (
        policies.kmeans_hover(sc, state, altitude),
        policies.kmeans_target(sc, state, altitude),
    )


def demo_altitude(sc: Scenario, cfg: AlgoConfig) -> float:
    """``DemoConfig.demo_altitude`` in metres: -1 is z_min, 1 is z_max, linear between."""
    return sc.z_min + (cfg.demos.demo_altitude + 1.0) / 2.0 * (sc.z_max - sc.z_min)


#: The demonstrators of ``DemoConfig.demo``: ``demo(sc, state, altitude [m]) ->
#: (Decision, flight target (..., N, 3) [m] or None)``.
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
    slot_completion = "greedy"

    def decode(self, actions: Any, es: Any = None) -> Any:
        es = self.env_state if es is None else es
        d = super().decode(actions, es)
        sc = self.scenario_of(es)
        if self.device is None:
            return set_shares(self.allocation, sc, es.sim, d, self.slot_completion)
        # on a torch device: the solvers run on numpy, the decision comes back
        out = set_shares(self.allocation, sc, es.sim.to(None), d.to(None), self.slot_completion)
        return out.to(self.device)


def placement_potential(sc: Scenario, state: Any) -> np.ndarray:
    """``(...,)`` δ̄(s): the mean over MTs of the similarity of each MT's best
    covering UAV (0 for an MT no UAV covers) at the state's positions — δ(t) of the
    slot if every task were offloaded there (SPEC §5). The shaping potential of
    ``ObjectiveConfig.shaping``; numpy."""
    from uavopt import abg_similarity, channel_state

    ch = channel_state(sc, state.uav_pos, state.mt_pos)
    best = np.where(ch.cover, abg_similarity(sc, ch.sinr), 0.0).max(axis=-2)
    return best.mean(axis=-1)


def dims_of(sc: Scenario, cfg: AlgoConfig, ranges: ScenarioRanges | None = None) -> Dims:
    """The network sizes of a scenario for an algorithm (with ``ranges``: padded to
    their largest M, :attr:`rl.nets.Dims.padded`)."""
    geometry = (
        float(sc.area_side),
        float(sc.z_min),
        float(sc.z_max),
        float(sc.v_max * sc.dt),
        float(sc.r_u2m),
        float(FLIGHT_ENCODINGS.index(cfg.encoding.flight)),
    )
    allocate = cfg.encoding.allocation is not None
    if ranges is None:
        return Dims(sc.n_uav, sc.n_mt, obs_dim(sc), state_dim(sc), allocate, geometry)
    m, lo = ranges.m_max, int(ranges.ranges.get("n_mt", (sc.n_mt,))[0])
    big = obs_dim(sc.replace(n_mt=m))
    sd = padded_state_dim(sc.n_uav, m)
    return Dims(sc.n_uav, m, big, sd, allocate, geometry, padded=True, m_min=lo)


def make_env(
    sc: Scenario,
    cfg: AlgoConfig,
    num_envs: int,
    seed: int,
    horizon: int | None,
    ranges: ScenarioRanges | None = None,
) -> BatchedEnv:
    """The (numpy) training environments of an algorithm (``ranges``: each episode
    draws its scenario, see :class:`uavopt.env.BatchedEnv`)."""
    cls = HybridEnv if cfg.encoding.allocation is not None else BatchedEnv
    m = sc.n_mt if ranges is None else ranges.m_max
    layout = layout_of(sc.n_uav, m, cfg)
    env = cls(sc, num_envs=num_envs, seed=seed, horizon=horizon, layout=layout, ranges=ranges,
              all_mts=cfg.encoding.observe_all)  # fmt: skip
    if cfg.encoding.allocation is not None:
        env.allocation, env.slot_completion = cfg.encoding.allocation, cfg.encoding.slot_completion
    return env


def buffer_fields(
    cfg: AlgoConfig, dims: Dims, sc: Scenario
) -> dict[str, tuple[tuple[int, ...], Any]]:
    """The replay buffer's fields of an algorithm: name -> (shape per transition,
    dtype) (observations, the graph's fields for HAN learners, actions, rewards...)."""
    n, m = dims.n_uav, dims.n_mt
    f32 = torch.float32
    per: dict[str, tuple[tuple[int, ...], Any]] = {"obs": ((n, dims.obs_dim), f32)}
    if cfg.networks.encoder == "han":
        kinds = {"float": f32, "bool": torch.bool}
        spec = graph_spec(n, m)
        per.update({k: (spec[k][0], kinds[spec[k][1]]) for k in GRAPH_FIELDS})
        if cfg.networks.han_skip:
            per["state"] = ((dims.state_dim,), f32)
    else:
        per["state"] = ((dims.state_dim,), f32)
    out = dict(per)
    out.update({f"next_{k}": v for k, v in per.items()})
    out["action"] = ((n, dims.act_dim), f32)
    if cfg.demos.demo is not None:
        out["demo"] = ((), f32)  # 1 where "expert" holds the demonstrator's label
        out["expert"] = ((n, dims.act_dim), f32)  # the demonstrator's action (rl.nets.bc_loss)
    out["reward"] = ((), f32)
    out["terminated"] = ((), f32)
    if cfg.learning.n_step > 1:
        out["discount"] = ((), f32)  # γ^k (0 after a termination) of the bootstrap
    return out


class NStepWindow:
    """The last ``n`` one-step transitions of ``B`` synchronous environments, turned
    into ``n``-step ones (:attr:`rl.config.LearningConfig.n_step`).

    :meth:`push` takes one batched transition (the buffer's fields without
    ``discount``) and returns the ``n``-step transitions that are complete: the
    oldest one once ``n`` are held, and all held ones at the episode's end (each
    then shorter, bootstrapping from the final observation). Each carries the
    first transition's observation and action, ``reward = Σ_k γ^k r_k`` (a
    termination stops the sum), the last one's ``next_*`` fields and ``discount =
    γ^k`` of the bootstrap (0 after a termination).
    """

    def __init__(self, n: int, gamma: float) -> None:
        self.n, self.gamma = int(n), float(gamma)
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
        out["terminated"] = 1.0 - (disc > 0).to(disc.dtype)
        return out


def as_tensors(o: Any, cfg: AlgoConfig, device: torch.device) -> dict[str, torch.Tensor]:
    """The buffer's fields of one environment output (numpy) as tensors."""

    def t(x: Any) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(x))
        return x.to(device, torch.float32 if x.is_floating_point() else x.dtype)

    d = {"obs": t(o.obs)}
    if cfg.networks.encoder == "han":
        d.update({k: t(getattr(o.graph, k)) for k in GRAPH_FIELDS})
        if cfg.networks.han_skip:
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
    try:
        save_figure(fig, path, dpi=110)
    finally:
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


class Trainer:
    """One training run: environments, learner, replay buffer and the run's logs.

    :meth:`run` is the loop, one iteration per step of the ``num_envs``
    environments: :meth:`act` (uniform warm-up actions, then the actor's with
    exploration noise; demonstrations where ``DemoConfig.demo`` asks), :meth:`step`
    (the environments' step, the transition into the buffer), :meth:`learn`
    (``updates_per_iter`` updates once ``warmup`` transitions are in), then at their
    times :meth:`end_episode` (a ``train.csv`` row), :meth:`evaluate` (an
    ``eval.csv`` row, ``best.pt``) and :meth:`checkpoint` (:mod:`rl.checkpoint`).
    :func:`train` builds one and runs it.
    """

    def __init__(
        self,
        cfg: AlgoConfig,
        sc: Scenario,
        seed: int,
        tcfg: TrainConfig,
        out: str | Path,
        meta: dict[str, Any] | None = None,
    ) -> None:
        self.cfg, self.sc, self.seed, self.tcfg, self.meta = cfg, sc, int(seed), tcfg, meta
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        if tcfg.threads:
            torch.set_num_threads(tcfg.threads)
        self.device = torch.device(tcfg.device)
        self.ranges = None if tcfg.randomize is None else ScenarioRanges(sc, tcfg.randomize)
        if self.ranges is not None and cfg.update == "sac":
            raise ConfigError(
                f"{cfg.name}: randomised scenarios are not supported for SAC learners (the "
                "entropy term would count the padding's action entries); use a TD3 or "
                "DDPG algorithm"
            )
        self.dims = dims_of(sc, cfg, self.ranges)
        self.env = make_env(sc, cfg, tcfg.num_envs, seed, tcfg.horizon, self.ranges)
        self.learner = Learner(cfg, self.dims, self.device, seed)
        self.buffer = ReplayBuffer(
            min(cfg.learning.buffer_size, max(tcfg.steps, tcfg.num_envs)),
            buffer_fields(cfg, self.dims, sc),
            self.device,
        )
        self.identity = run_identity(cfg, sc, seed, tcfg)
        self.b = b = tcfg.num_envs
        self.demo_rows = max(1, round(cfg.demos.demo_fraction * b))
        self.total_iters = math.ceil(tcfg.steps / b)
        self.window = None
        if cfg.learning.n_step > 1:
            self.window = NStepWindow(cfg.learning.n_step, cfg.learning.gamma)
        self.ckpt = self.out / "checkpoint.pt"
        # the run's state (all of it in a checkpoint)
        self.it, self.wall = 0, 0.0
        self.train_rows: list[dict[str, Any]] = []
        self.eval_rows: list[dict[str, Any]] = []
        self.episode = (np.zeros(b), np.zeros(b), np.zeros(b))  # return, Σ δ, Σ latency
        self.last_loss: dict[str, float] = {}
        self.env_out: Any = None  # the environments' output the run starts from
        self.cur: dict[str, torch.Tensor] = {}  # ... and the latest, as buffer fields
        self.phi: Any = 0.0
        self.t0 = time.perf_counter()

    # -- the run's state ---------------------------------------------------------------

    def start(self, resume: bool = True) -> None:
        """Reset the environments, or continue from ``checkpoint.pt`` when ``resume``
        and it exists (it must be this run's: :func:`rl.checkpoint.load_checkpoint`)."""
        if not (resume and self.ckpt.exists()):
            self.env_out = self.env.reset()
            return
        s = load_checkpoint(self.ckpt, self.identity, self.device)
        self.learner.load_state_dict(s["learner"])
        self.buffer.load_state_dict(s["buffer"])
        self.env_out = self.env.load_state_dict(s["env"])
        self.it, self.wall = s["iteration"], s["wall_s"]
        self.episode = s["episode"]
        self.train_rows, self.eval_rows = s["train_rows"], s["eval_rows"]
        self.last_loss = s["last_loss"]
        if self.window is not None:
            self.window.held = s.get("n_step_window", [])

    def checkpoint(self) -> None:
        state = {
            "learner": self.learner.state_dict(),
            "buffer": self.buffer.state_dict(),
            "env": self.env.state_dict(),
            "iteration": self.it,
            "wall_s": self.wall_s(),
            "episode": self.episode,
            "train_rows": self.train_rows,
            "eval_rows": self.eval_rows,
            "last_loss": self.last_loss,
            **({"n_step_window": self.window.held} if self.window is not None else {}),
        }
        save_checkpoint(self.ckpt, self.identity, state, self.it * self.b)

    def wall_s(self) -> float:
        """[s] the run's wall clock, summed over every resumed part of it."""
        return self.wall + time.perf_counter() - self.t0

    def record(self, **extra: Any) -> dict[str, Any]:
        """The record saved with a policy (:func:`rl.policy.save_policy`)."""
        return {
            "algo": self.cfg.name,
            "preset": self.cfg.preset,
            "scenario": self.sc.name,
            "seed": self.seed,
            "env_steps": self.it * self.b,
            "updates": self.learner.updates,
            "wall_s": round(self.wall_s(), 1),
            "train": dataclasses.asdict(self.tcfg),
            **(self.meta or {}),
            **extra,
        }

    # -- one iteration -----------------------------------------------------------------

    def act(self) -> tuple[torch.Tensor, torch.Tensor | None, bool]:
        """(actions ``(B, N, act_dim)``, the demonstrator's or None, whether this
        iteration is labelled by the demonstrator)."""
        cfg, b = self.cfg, self.b
        if self.it * b < self.tcfg.warmup:
            action = warmup_actions(cfg, self.dims, b, self.learner.gen)
        else:
            action = self.learner.act(self.cur["obs"], "explore")
        labelled = cfg.demos.demo is not None and self.it * b < cfg.demos.demo_steps
        expert = None
        if labelled:
            # the demonstrator's action at every environment's state (DAgger labels:
            # the learner's own states too); the first demo_rows environments execute it
            sc = self.env.scenario_of()
            decision, target = DEMONSTRATORS[cfg.demos.demo](
                sc, self.env.state, demo_altitude(sc, cfg)
            )
            expert = self.env.encode(decision, target)[..., : self.dims.act_dim]
            expert = torch.as_tensor(expert, dtype=action.dtype, device=self.device)
            action[: self.demo_rows] = expert[: self.demo_rows]
        return action, expert, labelled

    def step(self, action: torch.Tensor, expert: torch.Tensor | None, labelled: bool) -> dict:
        """Step the environments with ``action``, store the transition; the step's info."""
        cfg, env, device = self.cfg, self.env, self.device
        sc = env.scenario_of()  # the episode's (drawn with TrainConfig.randomize)
        raw = self.dims.to_env(action).double().cpu().numpy()
        nxt_out, reward, terminated, _truncated, info = env.step(raw)
        learn_reward = np.asarray(reward)[:, 0]
        if cfg.objective.shaping:
            # potential-based shaping of what the learner sees (not of what is reported)
            phi_next = cfg.objective.shaping * placement_potential(
                sc, info.get("final_state", env.state)
            )
            learn_reward = learn_reward + cfg.learning.gamma * phi_next - self.phi
            self.phi = phi_next
        nxt = as_tensors(info.get("final", nxt_out), cfg, device)
        trans = {**self.cur, **{f"next_{k}": v for k, v in nxt.items()}}
        trans["action"] = action
        if cfg.demos.demo is not None:
            trans["demo"] = torch.full((self.b,), float(labelled), device=device)
            trans["expert"] = expert if labelled else torch.zeros_like(action)
        trans["reward"] = torch.tensor(learn_reward, dtype=torch.float32, device=device)
        trans["terminated"] = torch.as_tensor(
            np.asarray(terminated), dtype=torch.float32, device=device
        )
        if self.window is None:
            self.buffer.add(trans)
        else:
            for t in self.window.push(trans, end="final" in info):
                self.buffer.add(t)
        m = info["metrics"]
        ep_ret, ep_sim, ep_lat = self.episode
        ep_ret += np.asarray(reward)[:, 0]
        ep_sim += np.asarray(m.similarity)
        ep_lat += np.asarray(m.latency).mean(-1)
        self.cur = as_tensors(nxt_out, cfg, device) if "final" in info else nxt
        if cfg.objective.shaping and "final" in info:  # the next episode's state and scenario
            self.phi = cfg.objective.shaping * placement_potential(env.scenario_of(), env.state)
        return info

    def learn(self, log: bool) -> None:
        """The behaviour-cloning warm start once, then ``updates_per_iter`` updates
        (after the warm-up); ``log``: keep this iteration's losses for train.csv."""
        cfg, learner = self.cfg, self.learner
        if self.it * self.b < self.tcfg.warmup or len(self.buffer) < cfg.learning.batch_size:
            return
        while learner.cloned < cfg.demos.bc_pretrain:
            batch = self.buffer.sample(cfg.learning.batch_size, learner.gen)
            self.last_loss["bc_loss"] = float(learner.clone_step(batch))
        for _ in range(self.tcfg.updates_per_iter):
            losses = learner.update(self.buffer.sample(cfg.learning.batch_size, learner.gen))
        if log:
            self.last_loss = {k: float(v) for k, v in losses.items()}

    def end_episode(self) -> dict[str, Any]:
        """The finished episodes' ``train.csv`` row (means over the environments)."""
        horizon = self.env.horizon
        ep_ret, ep_sim, ep_lat = self.episode
        row = {
            "iteration": self.it,
            "env_steps": self.it * self.b,
            "updates": self.learner.updates,
            "wall_s": round(self.wall_s(), 3),
            "return": float(ep_ret.mean()),
            "similarity": float(ep_sim.mean() / horizon),
            "latency": float(ep_lat.mean() / horizon),
            **{k: self.last_loss.get(k, float("nan")) for k in LOSS_KEYS},
        }
        self.train_rows.append(row)
        self.episode = (np.zeros(self.b), np.zeros(self.b), np.zeros(self.b))
        return row

    def evaluate(self) -> dict[str, Any]:
        """Evaluate the deterministic actor on the evaluation seeds: an ``eval.csv``
        row (means over the seeds), and ``best.pt`` when it is the best so far."""
        tcfg = self.tcfg
        pol = LearnedPolicy(self.learner.actor, self.cfg, self.dims, self.device)
        rows = evaluate_policy(self.sc, pol, list(tcfg.eval_seeds), tcfg.eval_horizon)
        self.learner.actor.train()
        best_before = max((r["return"] for r in self.eval_rows), default=-math.inf)
        row = {
            "iteration": self.it,
            "env_steps": self.it * self.b,
            "updates": self.learner.updates,
            "wall_s": round(self.wall_s(), 3),
            **_mean_rows(rows, EVAL_KEYS),
        }
        self.eval_rows.append(row)
        write_csv(self.out / "eval.csv", self.eval_rows)
        if row["return"] > best_before:
            # checkpoint selection by evaluation: the actor of the best evaluation
            selected = {k: row[k] for k in ("env_steps", "return")}
            selected["eval_seeds"] = list(tcfg.eval_seeds)
            save_policy(self.out / "best.pt", self.learner.actor, self.cfg, self.dims,
                        self.record(selected=selected))  # fmt: skip
        return row

    # -- the loop ----------------------------------------------------------------------

    def run(self, progress: bool = True, stop_after: int | None = None) -> TrainResult:
        """Train to ``steps`` transitions (or ``stop_after``, after a checkpoint, as if
        killed there); the last actor goes to ``policy.pt``."""
        from tqdm import tqdm

        cfg, tcfg, b = self.cfg, self.tcfg, self.b
        if self.env_out is None:  # start() not called: resume or reset, as train() does
            self.start()
        writer = _tensorboard_writer(self.out) if tcfg.tensorboard else None
        self.t0 = time.perf_counter()
        bar = tqdm(total=self.total_iters * b, initial=self.it * b, disable=not progress,
                   unit="step", desc=cfg.name)  # fmt: skip
        eval_every = max(1, tcfg.eval_every // b)
        ckpt_every = max(1, tcfg.checkpoint_every // b)
        stop_it = self.total_iters
        if stop_after is not None:
            stop_it = min(stop_it, math.ceil(stop_after / b))
        self.cur = as_tensors(self.env_out, cfg, self.device)
        self.phi = 0.0  # the shaping potential of the current state
        if cfg.objective.shaping:
            self.phi = cfg.objective.shaping * placement_potential(
                self.env.scenario_of(), self.env.state
            )
        while self.it < stop_it:
            action, expert, labelled = self.act()
            info = self.step(action, expert, labelled)
            ended = "final" in info
            self.it += 1
            self.learn(log=self.it % 50 == 0 or ended)
            if ended:
                row = self.end_episode()
                if writer is not None:
                    for key in ("return", "similarity", "latency", *LOSS_KEYS):
                        writer.add_scalar(f"train/{key}", row[key], row["env_steps"])
                last = f"{self.eval_rows[-1]['return']:.2f}" if self.eval_rows else "-"
                bar.set_postfix(ret=f"{row['return']:.2f}", evalret=last)
            if self.it % eval_every == 0 or self.it == self.total_iters:
                row = self.evaluate()
                if writer is not None:
                    for key in EVAL_KEYS:
                        writer.add_scalar(f"eval/{key}", row[key], self.it * b)
                    writer.flush()
                bar.set_postfix(evalret=f"{row['return']:.2f}")
            if self.it % ckpt_every == 0 or self.it == stop_it:
                if self.train_rows:
                    write_csv(self.out / "train.csv", self.train_rows)
                self.checkpoint()
            bar.update(b)
        bar.close()
        self.env_out = self.env.output()  # where a further run() continues from
        if writer is not None:
            writer.close()
        policy = self.out / "policy.pt"
        save_policy(policy, self.learner.actor, cfg, self.dims, self.record())
        if self.eval_rows:
            title = f"{cfg.name}, {self.sc.name}, seed {self.seed}"
            _plot_curve(self.out / "curve.png", self.eval_rows, title)
        final = {k: self.eval_rows[-1][k] for k in EVAL_KEYS} if self.eval_rows else {}
        return TrainResult(self.out, policy, final, self.it * b, self.learner.updates,
                           self.wall_s())  # fmt: skip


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
    trainer = Trainer(cfg, sc, seed, tcfg, out, meta)
    trainer.start(resume)
    return trainer.run(progress, stop_after)
