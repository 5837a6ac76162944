"""On-policy learning at scale: MAPPO and IPPO on the batched environment.

The baseline that trades sample efficiency for cheap samples, on the same parts as
the off-policy scale recipe (:mod:`rl.scale`): ``B`` scenarios of
:class:`uavopt.env.BatchedEnv` on one torch device, the same observations, global
state and graph, the same actor (:class:`rl.nets.Actor`, MLP or HAN encoder, the
``flight_spread`` zero output), the same learner reward (curriculum and
``reward_scale``), evaluation paired against ``kmeans-high``, checkpoints and run
folder. Each rollout steps the ``B`` scenarios ``rollout_len`` slots with the
current policy and keeps what the update reads (observations, the value's inputs,
the Gaussian samples, their log-probabilities and the values, all computed once at
collection); then :func:`ppo_update` (CleanRL's ``ppo_continuous_action`` layout)
makes ``epochs`` passes over it in minibatches of ``batch_size``.

- **Policy.** A diagonal Gaussian over the actor's pre-activations ``u`` ~ N(μ(o),
  σ²), μ the actor's output (its last layer starts at 1/100 of its default size,
  so the untrained policy's mean is the config's zero action: the spread waypoints,
  no migration), log σ a learned parameter per agent and action entry (state
  independent, ``log_std_init``). The environment executes ``a = g(u)``, the
  actor's deterministic decoding (:func:`rl.nets.squash`, ``"exec"``): flight and
  shares ``tanh(u)`` (tanh-squashed, not clipped: the saved policy's deterministic
  action ``g(μ)`` is then the one ``uavopt evaluate`` runs), offloading scores
  ``2 σ(u) - 1``, migration the argmax of ``u`` plus the keep bias per MT. The
  learner stores ``u`` and the Gaussian log-density of ``u``; the density of the
  executed squashed entries is ``log N(u) - Σ log(1 - tanh²(u))``
  (:func:`squashed_log_prob`), whose correction does not depend on the parameters
  and so cancels in the ratio (tested): the ratio reads the Gaussian densities of
  the stored ``u``, and the correction enters the reported entropy of the executed
  action (``action_entropy`` in ``train.csv``). The entropy bonus is the
  Gaussian's (``Σ log σ + const`` per agent): the squashed entropy's Jacobian term
  would pull every mean to tanh's centre, the centre of the area, where the UAVs
  collide.
- **Values.** MAPPO (``update="mappo"``): one centralised value ``V(s)`` of the
  global state (MLP) or of the slot graph (HAN; with ``han_skip`` the state
  beside it), :class:`CentralValue`, one advantage shared by the agents (one team
  reward). IPPO (``update="ippo"``): each agent's value ``V_i(o_i)`` of its own
  observation (its ego graph for HAN), :class:`LocalValue`, an advantage per agent.
- **Returns.** GAE(λ) (:func:`gae`) over the rollout; at the rollout's end it
  bootstraps from the value of the current state, at the horizon (truncation, not
  termination: the environment has no terminal state) from the value of the final
  state, and it never carries across an episode's end.
- **Update.** Per-agent ratios of the new to the collection-time density, the
  clipped surrogate (:func:`clipped_surrogate`), advantages normalised per
  minibatch, the entropy bonus, the value's squared error (clipped around its
  collection-time value with ``vf_clip`` > 0), Adam for the actor and log σ at
  ``actor_lr`` and for the value at ``critic_lr``, each network's gradient clipped
  to ``max_grad_norm``, both rates annealed linearly to 0 over the run.

Settings: :class:`rl.scale_config.PPOConfig` beside the run's
:class:`rl.scale_config.ScaleConfig` (whose ``updates_per_iter``, ``warmup`` and
``noise_*`` do not apply). A checkpoint holds the rollout so far, so a run stopped
inside a rollout resumes to exactly the numbers of an uninterrupted one.
"""

import dataclasses
import math
from pathlib import Path
from typing import Any

import torch
from torch import nn

from uavopt import Scenario

from .config import ON_POLICY_UPDATES, AlgoConfig, ConfigError
from .learner import _adam
from .nets import Actor, Critic, Dims, StackedMLP, squash
from .scale import (
    ScaleResult,
    ScaleTrainer,
    _continuous,
    _fields_of,
    actor_forward,
    check_config,
    critic_embed,
    step_fields,
)
from .scale_config import OFF_POLICY_FIELDS, PPOConfig, ScaleConfig

__all__ = [
    "CentralValue",
    "LocalValue",
    "PPOConfig",
    "PPOLearner",
    "PPOTrainer",
    "Rollout",
    "clipped_surrogate",
    "gae",
    "gaussian_entropy",
    "gaussian_log_prob",
    "ppo_update",
    "squashed_log_prob",
    "tanh_log_det",
    "train_ppo",
]

_LOG_2PI = math.log(2 * math.pi)


# -- the policy's distribution -------------------------------------------------------


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """``(..., N)`` log N(u; mean, exp(log_std)²) summed over the action entries of
    ``u (..., N, A)`` (``log_std`` broadcasts: ``(N, A)``)."""
    z = (u - mean) * (-log_std).exp()
    return (-0.5 * z.pow(2) - log_std - 0.5 * _LOG_2PI).sum(-1)


def tanh_log_det(u: torch.Tensor, dims: Dims) -> torch.Tensor:
    """``(..., N)`` Σ log(1 - tanh²(u)) over the tanh-squashed entries of ``u (..., N,
    A)`` (flight and shares), as ``2 (log 2 - u - softplus(-2u))`` (no round-off to
    -inf where tanh saturates)."""
    mask = _continuous(dims, u)
    ld = 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))
    return (ld * mask).sum(-1)


def squashed_log_prob(
    mean: torch.Tensor, log_std: torch.Tensor, u: torch.Tensor, dims: Dims
) -> torch.Tensor:
    """``(..., N)`` the log-density of the executed action: the Gaussian's of ``u``
    less the log-Jacobian of tanh on the squashed entries (the change of variables
    ``a = tanh(u)``; the other entries as ``u``)."""
    return gaussian_log_prob(mean, log_std, u) - tanh_log_det(u, dims)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """``(N,)`` the Gaussian's entropy per agent, ``Σ (log σ + (1 + log 2π) / 2)``
    over the entries of ``log_std (N, A)``."""
    return (log_std + 0.5 * (1.0 + _LOG_2PI)).sum(-1)


def gae(
    reward: torch.Tensor,
    value: torch.Tensor,
    next_value: torch.Tensor,
    done: torch.Tensor,
    terminated: torch.Tensor,
    last_value: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a rollout of ``T`` slots.

    Args:
        reward: ``(T, B)`` the learner's rewards.
        value: ``(T, B, K)`` the values at collection (K = 1 MAPPO, N IPPO).
        next_value: ``(T, B, K)`` the value of the episode's final state where
            ``done`` (slot ``t`` ended it), else unread.
        done: ``(T, B)`` 1 where slot ``t`` ended an episode (horizon or
            termination): the advantage does not carry across it.
        terminated: ``(T, B)`` 1 where the episode ended in a terminal state (no
            bootstrap); 0 at the horizon (truncation bootstraps).
        last_value: ``(B, K)`` the value of the state after the rollout's last slot.
        gamma, lam: γ and λ.

    Returns:
        ``(advantages, returns)``, both ``(T, B, K)``; returns = advantages + values.
    """
    t_len = reward.shape[0]
    adv = torch.empty_like(value)
    carry = torch.zeros_like(last_value)
    for t in reversed(range(t_len)):
        d, term = done[t].unsqueeze(-1), terminated[t].unsqueeze(-1)
        nxt = value[t + 1] if t + 1 < t_len else last_value
        nxt = torch.where(d > 0, next_value[t], nxt)
        delta = reward[t].unsqueeze(-1) + gamma * (1.0 - term) * nxt - value[t]
        carry = delta + gamma * lam * (1.0 - d) * carry
        adv[t] = carry
    return adv, adv + value


def clipped_surrogate(ratio: torch.Tensor, adv: torch.Tensor, clip: float) -> torch.Tensor:
    """PPO's clipped surrogate loss ``mean(max(-A r, -A clip(r, 1 - ε, 1 + ε)))``
    (``ratio (..., N)``, ``adv`` broadcast to it): no gradient where the ratio has
    left the clip range in the direction the advantage favours."""
    return torch.max(-adv * ratio, -adv * ratio.clamp(1.0 - clip, 1.0 + clip)).mean()


# -- the value networks --------------------------------------------------------------


class CentralValue(Critic):
    """MAPPO's value ``V(s)``: :class:`rl.nets.Critic`'s encoder and inputs (the
    global state, or the slot graph's UAV embeddings and with ``han_skip`` the
    state) and a head on them alone (no action); ``(inputs) -> (..., 1)``."""

    def __init__(self, cfg: AlgoConfig, dims: Dims) -> None:
        super().__init__(cfg, dims)
        width = self.head.weights[0].shape[1] - dims.n_uav * dims.act_dim  # less the action
        self.head = StackedMLP(1, width, cfg.networks.hidden, cfg.networks.layers, 1)

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:  # type: ignore[override]
        """The network's own forward (the learner runs :func:`rl.scale.critic_embed`)."""
        return self.head(self.embed(self.prepare(inputs)))

    def fast(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """:meth:`forward` through :func:`rl.scale.critic_embed` (the same up to
        round-off)."""
        return self.head(critic_embed(self, self.prepare(inputs)))


class LocalValue(Actor):
    """IPPO's values ``V_i(o_i)``: :class:`rl.nets.Actor`'s encoder and head layout
    (per agent unless ``share_params``) with one output; ``obs (..., N, obs_dim) ->
    (..., N, 1)``."""

    def __init__(self, cfg: AlgoConfig, dims: Dims) -> None:
        super().__init__(cfg, dims)
        width = self.head.weights[0].shape[1]
        self.head = StackedMLP(self.head.groups, width, cfg.networks.hidden, cfg.networks.layers, 1)
        self.spread = None  # no waypoint offset on a value

    def fast(self, obs: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` through :func:`rl.scale.actor_forward`."""
        return actor_forward(self, obs)


# -- the learner ---------------------------------------------------------------------


class PPOLearner:
    """The actor, log σ, the value network, their Adam optimisers and the generator
    of every draw (Gaussian samples, minibatch permutations).

    Args:
        cfg: an on-policy config (``update`` ``"mappo"`` or ``"ippo"``).
        pcfg: the PPO settings (``log_std_init``).
        dims: scenario sizes.
        device: torch device.
        seed: the parameters' initialisation (in a forked global RNG) and the
            learner's generator.
    """

    def __init__(
        self, cfg: AlgoConfig, pcfg: PPOConfig, dims: Dims, device: Any = "cpu", seed: int = 0
    ) -> None:
        self.cfg, self.pcfg, self.dims = cfg, pcfg, dims
        self.device = torch.device(device)
        self.central = cfg.update == "mappo"
        self.gen = torch.Generator(device=self.device)
        self.gen.manual_seed(int(seed))
        with torch.random.fork_rng(devices=[]):
            torch.default_generator.manual_seed(int(seed))
            actor = Actor(cfg, dims)
            value = CentralValue(cfg, dims) if self.central else LocalValue(cfg, dims)
        with torch.no_grad():  # the untrained mean is the zero action (CleanRL's 0.01)
            for head in (actor.head, actor.mt_head, actor.flight_head):
                if head is not None:
                    head.weights[-1].mul_(0.01)
                    head.biases[-1].mul_(0.01)
        self.actor = actor.to(self.device)
        self.value = value.to(self.device)
        self.log_std = nn.Parameter(
            torch.full((dims.n_uav, dims.act_dim), pcfg.log_std_init, device=self.device)
        )
        self.actor_params = [*self.actor.parameters(), self.log_std]
        self.value_params = list(self.value.parameters())
        self.actor_opt = _adam(self.actor_params, cfg.learning.actor_lr)
        self.value_opt = _adam(self.value_params, cfg.learning.critic_lr)
        self.updates = 0  # minibatch gradient steps
        self.samples = 0  # learner samples (minibatch rows over all steps)

    def value_of(self, b: dict[str, torch.Tensor]) -> torch.Tensor:
        """``(B, K)`` values of a batch's fields (K = 1 MAPPO, N IPPO)."""
        if self.central:
            return self.value.fast(b)
        return self.value.fast(b["obs"]).squeeze(-1)

    @torch.no_grad()
    def act(
        self, cur: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(u, log_prob, action, value)`` of the current fields: the Gaussian sample
        ``(B, N, A)`` of the pre-activations, its log-density ``(B, N)``, the
        executed action ``g(u)`` ``(B, N, A)`` and the value ``(B, K)``."""
        mean = actor_forward(self.actor, cur["obs"])
        eps = torch.randn(mean.shape, generator=self.gen, device=mean.device, dtype=mean.dtype)
        u = mean + self.log_std.exp() * eps
        logp = gaussian_log_prob(mean, self.log_std, u)
        a, _ = squash(self.cfg, self.dims, u, "exec")
        return u, logp, a, self.value_of(cur)

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "value": self.value.state_dict(),
            "log_std": self.log_std.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(),
            "value_opt": self.value_opt.state_dict(),
            "updates": self.updates,
            "samples": self.samples,
            "gen": self.gen.get_state(),
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.actor.load_state_dict(s["actor"])
        self.value.load_state_dict(s["value"])
        with torch.no_grad():
            self.log_std.copy_(s["log_std"])
        self.actor_opt.load_state_dict(s["actor_opt"])
        self.value_opt.load_state_dict(s["value_opt"])
        self.updates, self.samples = int(s["updates"]), int(s["samples"])
        self.gen.set_state(s["gen"].cpu())


def ppo_update(
    lr: PPOLearner,
    batch: dict[str, torch.Tensor],
    pcfg: PPOConfig,
    frac: float = 1.0,
    minibatch: int | None = None,
) -> dict[str, torch.Tensor]:
    """``pcfg.epochs`` passes of clipped-surrogate PPO over a flattened rollout.

    Args:
        lr: the learner (its networks, optimisers and generator).
        batch: ``(S, ...)`` fields: ``obs`` and the value's inputs, ``u`` (the
            Gaussian samples), ``logp`` ``(S, N)`` (their log-densities at
            collection), ``value``, ``adv`` and ``ret`` ``(S, K)``.
        frac: the learning rates' share of their configured values (annealing).
        minibatch: rows per gradient step (default ``lr.cfg.learning.batch_size``).

    Returns:
        The last minibatch's detached ``pg_loss``, ``v_loss``, ``entropy``,
        ``approx_kl`` and ``clipfrac``, and ``explained_var`` of the collection-time
        values over the batch.
    """
    cfg = lr.cfg
    n = batch["u"].shape[0]
    size = minibatch or cfg.learning.batch_size
    for opt, base in (
        (lr.actor_opt, cfg.learning.actor_lr),
        (lr.value_opt, cfg.learning.critic_lr),
    ):
        for group in opt.param_groups:
            group["lr"] = frac * base
    out: dict[str, torch.Tensor] = {}
    for _epoch in range(pcfg.epochs):
        perm = torch.randperm(n, generator=lr.gen, device=lr.gen.device)
        for idx in perm.split(size):
            mb = {k: v[idx] for k, v in batch.items()}
            # the policy: per-agent ratios, the clipped surrogate, the entropy bonus
            mean = actor_forward(lr.actor, mb["obs"])
            log_ratio = gaussian_log_prob(mean, lr.log_std, mb["u"]) - mb["logp"]
            ratio = log_ratio.exp()
            adv = mb["adv"]
            if pcfg.norm_adv and adv.numel() > 1:
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            pg_loss = clipped_surrogate(ratio, adv, pcfg.clip)
            entropy = gaussian_entropy(lr.log_std).mean()
            actor_loss = pg_loss - pcfg.ent_coef * entropy
            # the value: squared error to the GAE returns, clipped optionally
            v = lr.value_of(mb)
            v_loss = (v - mb["ret"]).pow(2)
            if pcfg.vf_clip > 0:
                v_clipped = mb["value"] + (v - mb["value"]).clamp(-pcfg.vf_clip, pcfg.vf_clip)
                v_loss = torch.max(v_loss, (v_clipped - mb["ret"]).pow(2))
            v_loss = 0.5 * v_loss.mean()
            for opt, loss, params in (
                (lr.actor_opt, actor_loss, lr.actor_params),
                (lr.value_opt, v_loss, lr.value_params),
            ):
                opt.zero_grad(set_to_none=True)
                loss.backward(inputs=params)
                nn.utils.clip_grad_norm_(params, pcfg.max_grad_norm)
                opt.step()
            lr.updates += 1
            lr.samples += len(idx)
            with torch.no_grad():
                out = {
                    "pg_loss": pg_loss.detach(),
                    "v_loss": v_loss.detach(),
                    "entropy": entropy.detach(),
                    "approx_kl": ((ratio - 1) - log_ratio).mean(),
                    "clipfrac": ((ratio - 1).abs() > pcfg.clip).float().mean(),
                }
    y, v0 = batch["ret"], batch["value"]
    out["explained_var"] = 1 - (y - v0).var() / y.var().clamp_min(1e-12)
    return out


# -- the rollout ---------------------------------------------------------------------


class Rollout:
    """``T`` slots of the ``B`` scenarios: each slot's fields (observations and the
    value's inputs), the Gaussian samples ``u``, their log-densities, the values,
    the learner's rewards, the episode ends and the final states' values, on the
    learner's device (allocated once)."""

    def __init__(
        self,
        t_len: int,
        b: int,
        fields: dict[str, tuple[tuple[int, ...], torch.dtype]],
        dims: Dims,
        k: int,
        device: Any,
    ) -> None:
        f32 = torch.float32
        n, a = dims.n_uav, dims.act_dim
        spec = {
            **fields,
            "u": ((n, a), f32),
            "logp": ((n,), f32),
            "value": ((k,), f32),
            "reward": ((), f32),
            "done": ((), f32),
            "terminated": ((), f32),
            "next_value": ((k,), f32),
        }
        self.fields = tuple(fields)
        self.data = {
            name: torch.zeros((t_len, b, *shape), dtype=dt, device=device)
            for name, (shape, dt) in spec.items()
        }
        self.t_len, self.t = t_len, 0

    def add(self, row: dict[str, torch.Tensor]) -> None:
        """One slot's entries (every field of the rollout, ``(B, ...)``)."""
        for name, buf in self.data.items():
            buf[self.t] = row[name]
        self.t += 1

    def batch(self, last_value: torch.Tensor, gamma: float, lam: float) -> dict[str, torch.Tensor]:
        """The slots so far with their GAE advantages and returns, flattened to
        ``(t · B, ...)``."""
        d = {k: v[: self.t] for k, v in self.data.items()}
        adv, ret = gae(
            d["reward"], d["value"], d["next_value"], d["done"], d["terminated"],
            last_value, gamma, lam,
        )  # fmt: skip
        keep = (*self.fields, "u", "logp", "value")
        out = {k: d[k].flatten(0, 1) for k in keep}
        out.update(adv=adv.flatten(0, 1), ret=ret.flatten(0, 1))
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"t": self.t, "data": {k: v[: self.t].cpu() for k, v in self.data.items()}}

    def load_state_dict(self, s: dict[str, Any]) -> None:
        self.t = int(s["t"])
        for k, v in s["data"].items():
            self.data[k][: self.t] = v.to(self.data[k].device)


# -- the trainer ---------------------------------------------------------------------


class PPOTrainer(ScaleTrainer):
    """One on-policy scale run: :class:`rl.scale.ScaleTrainer`'s environments,
    learner reward, evaluations, records, checkpoints and loop, with a
    :class:`PPOLearner` and a :class:`Rollout` instead of a replay buffer: each
    iteration steps the B scenarios with the policy's samples, and every
    ``rollout_len`` iterations (and at the run's end) :func:`ppo_update` learns from
    the rollout."""

    LOSS_KEYS = ("pg_loss", "v_loss", "entropy", "action_entropy", "approx_kl", "clipfrac")
    LOSS_KEYS += ("explained_var", "lr_frac")

    def __init__(
        self,
        cfg: AlgoConfig,
        sc: Scenario,
        seed: int,
        scfg: ScaleConfig,
        pcfg: PPOConfig,
        out: str | Path,
        meta: dict[str, Any] | None = None,
    ) -> None:
        if cfg.update not in ON_POLICY_UPDATES:
            raise ConfigError(
                f"{cfg.name}: the on-policy trainer runs update {ON_POLICY_UPDATES}, not "
                f"{cfg.update!r} (rl.scale.ScaleTrainer runs it)"
            )
        check_config(cfg)  # (ScaleTrainer checks it again)
        bad = [k for k in ("afterstate", "known_cost") if cfg.get(k)]
        if bad:
            raise ConfigError(
                f"{cfg.name}: {' and '.join(bad)} read the action, which a state value "
                "does not; set them to False"
            )
        terms = ("flight_prior", "offload_prior", "share_prior", "preact_penalty")
        pulls = [k for k in (*terms, "flight_smoothness") if cfg.get(k)]
        if pulls:
            raise ConfigError(
                f"{cfg.name}: the on-policy update has no {' or '.join(pulls)} term; set "
                f"{' and '.join(pulls)} to 0 (or use a preset without them, e.g. scratch-v1)"
            )
        if scfg.precision != "float32":
            raise ConfigError(
                f"{cfg.name}: the on-policy update runs in float32, not precision="
                f"{scfg.precision} (the off-policy learners take bfloat16)"
            )
        self.pcfg = pcfg
        super().__init__(cfg, sc, seed, scfg, out, meta)

    def _build(self) -> None:
        cfg, dims = self.cfg, self.dims
        self.learner = PPOLearner(cfg, self.pcfg, dims, self.device, self.seed)
        central = self.learner.central
        obs = {"obs": ((dims.n_uav, dims.obs_dim), torch.float32)}
        self.fields = step_fields(cfg, dims) if central else obs
        k = 1 if central else dims.n_uav
        self.rollout = Rollout(self.pcfg.rollout_len, self.b, self.fields, dims, k, self.device)
        self.phases = math.ceil(self.total_iters / self.pcfg.rollout_len)

    def _identity(self) -> dict[str, Any]:
        identity = super()._identity()
        identity["ppo"] = dataclasses.asdict(self.pcfg)
        if self.pcfg.anneal_lr:  # the schedule spans the run
            identity["steps"] = self.scfg.steps
        return identity

    def _draw_sigma(self) -> None:
        """``train.csv``'s ``noise``: the policy's mean standard deviation (no draw)."""
        std = self.learner.log_std.detach().exp().mean()
        self.sigma = std.expand(self.b).clone()

    def samples(self) -> int:
        return self.learner.samples

    def record(self, **extra: Any) -> dict[str, Any]:
        rec = super().record(**extra)
        rec["scale"] = {k: v for k, v in rec["scale"].items() if k not in OFF_POLICY_FIELDS}
        rec["ppo"] = dataclasses.asdict(self.pcfg)
        return rec

    def _load(self) -> None:
        s = self._read_checkpoint()
        self._restore(s)
        self.rollout.load_state_dict(s["rollout"])

    def checkpoint(self) -> None:
        """The run's state with the rollout so far, atomically, and ``policy.pt``."""
        self._save({**self._state(), "rollout": self.rollout.state_dict()})

    def collect(self) -> bool:
        """One step of the B scenarios with the policy's samples and its rollout
        slot; whether it ended the episodes."""
        lr = self.learner
        u, logp, a, v = lr.act(self.cur)
        out, reward, terminated, _trunc, info = self.env.step(self.dims.to_env(a))
        m = info["metrics"]
        r = self.learn_reward(m)
        ended = "final" in info
        if ended:  # the truncated episode bootstraps from its final state's value
            with torch.no_grad():
                nv = lr.value_of(_fields_of(info["final"], self.fields))
        else:
            nv = torch.zeros_like(v)
        done = torch.full_like(r, float(ended))
        row = {**self.cur, "u": u, "logp": logp, "value": v, "reward": r, "done": done}
        row.update(terminated=terminated.float(), next_value=nv)
        self.rollout.add(row)
        self._tally(reward, r, m)
        self.cur = _fields_of(out, self.fields)
        self.it += 1
        return ended

    def learn(self, log: bool = False) -> None:
        """:func:`ppo_update` once the rollout is full (or the run ends), bootstrapped
        from the current state's value; its losses are kept for ``train.csv``."""
        ro, lr, pcfg = self.rollout, self.learner, self.pcfg
        if ro.t < ro.t_len and self.it < self.total_iters:
            return
        with torch.no_grad():
            batch = ro.batch(lr.value_of(self.cur), self.cfg.learning.gamma, pcfg.gae_lambda)
            # the executed action's log-density (squashed_log_prob at collection)
            logp_a = batch["logp"] - tanh_log_det(batch["u"], self.dims)
        phase = (self.it - 1) // pcfg.rollout_len  # 0 for the first rollout
        frac = 1.0 - phase / self.phases if pcfg.anneal_lr else 1.0
        losses = ppo_update(lr, batch, pcfg, frac)
        self.last_loss = {k: float(v) for k, v in losses.items()}
        self.last_loss.update(action_entropy=float(-logp_a.mean()), lr_frac=frac)
        ro.t = 0


def train_ppo(
    cfg: AlgoConfig,
    sc: Scenario,
    seed: int,
    scfg: ScaleConfig,
    pcfg: PPOConfig,
    out: str | Path,
    resume: bool = True,
    progress: bool = True,
    meta: dict[str, Any] | None = None,
    stop_after: int | None = None,
) -> ScaleResult:
    """Train an on-policy ``cfg`` (MAPPO, IPPO) on ``sc`` with ``seed``; files in
    ``out`` (the run folder of :func:`rl.scale.train_scale`).

    Args:
        resume: continue from ``out/checkpoint.pt`` when it exists (algorithm,
            scenario, seed, PPO settings and scale settings other than
            :data:`rl.scale_config.FREE_FIELDS` must match; with ``anneal_lr``
            ``steps`` too).
        progress: a tqdm bar (transitions/s, learner samples/s, the last evaluation).
        meta: extra entries of the saved records.
        stop_after: stop (after a checkpoint) once this many transitions are done.
    """
    trainer = PPOTrainer(cfg, sc, seed, scfg, pcfg, out, meta)
    trainer.start(resume)
    return trainer.run(progress, stop_after)
