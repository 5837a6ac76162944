"""Learning at scale: many parallel scenarios, large batches, a ratio of its own.

The recipe of FastTD3 (Seo et al. 2025) and PQN (Gallici et al. 2024) on the
project's own parts: ``B`` (hundreds to thousands) scenarios of
:class:`uavopt.env.BatchedEnv` stepped together on a torch device, every slot's
observations, global state and graph computed once there and kept once in a
:class:`rl.buffer.StepBuffer` on the same device, and ``updates_per_iter``
gradient updates on batches of thousands after each step of the ``B`` scenarios:

- transitions per update: ``B / updates_per_iter``; learner samples per
  transition (the update-to-data ratio): ``batch_size · updates_per_iter / B``
  (20 in ``scratch-v1``: B = 512, batch 2048, 5 updates);
- one update function per rule (:data:`UPDATES`: :func:`td3_update`,
  :func:`ddpg_update`, :func:`sac_update`) on the networks of :mod:`rl.nets`
  (so HAN-MATD3, MATD3, MADDPG and MASAC all train here);
- in an update each encoder runs once per sample: the critic's embedding of the
  slot graph serves both its own loss and the actor's (the actor ascends the
  critic as it was before this update's step, the network its target was
  computed against), both twins are one stacked head, and the actor's loss
  evaluates the first twin only;
- every fair lever is a documented :class:`ScaleConfig` field applied to every
  algorithm alike: a curriculum over δ_th or over the penalty weight annealed to
  the scenario's own value, reward scaling, per-scenario exploration noise (a
  scale drawn for each scenario at each episode start, FastTD3's mixed noise);
- from scratch: :func:`heuristic_prior` says whether a config's action encoding
  or training holds a heuristic's decision (the ``scratch-v1`` preset does not:
  waypoint flight whose zero output spreads the UAVs by agent identity,
  :attr:`rl.config.EncodingConfig.flight_spread`); every saved record carries it as
  ``heuristic_prior``;
- selection: every evaluation runs the deterministic policy on
  ``eval_seeds`` (10 by default, not the test seeds) through
  :func:`uavopt.rollout.run_episode`, paired per seed against a fixed reference
  policy (``kmeans-high``) on the same seeds (mean difference, its 95 %
  interval, wins, losses, a sign test); ``best.pt`` is the best evaluation,
  ``policy.pt`` the last, both in ``record.json``.

A run folder holds what :mod:`rl.train` writes (``checkpoint.pt``, ``policy.pt``,
``best.pt``, ``train.csv``, ``eval.csv``, ``curve.png``), plus ``reference.csv``
(the reference's episodes), ``record.json`` and ``replay/`` (the replay log, see
:meth:`rl.buffer.StepBuffer.save_log`). Checkpoints are atomic, written every
``checkpoint_every`` transitions, at the end and on Ctrl-C (after the iteration
in progress; a second Ctrl-C stops at once); the same command resumes to exactly
the numbers of an uninterrupted run.
"""

import dataclasses
import json
import math
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavopt import Scenario
from uavopt.env import BatchedEnv
from uavopt.io import atomic_write_text, note_saved, write_csv

from .buffer import StepBuffer
from .checkpoint import with_added_fields
from .config import AlgoConfig, ConfigError
from .learner import Learner
from .nets import GRAPH_FIELDS, Dims, layout_of, squash, warmup_actions
from .policy import LearnedPolicy, atomic_torch_save, evaluate_policy, save_policy
from .scale_config import CURRICULA, FREE_FIELDS, ScaleConfig, heuristic_prior

__all__ = [
    "CURRICULA",
    "SCALE_FORMAT",
    "UPDATES",
    "ScaleConfig",
    "ScaleLearner",
    "ScaleResult",
    "ScaleTrainer",
    "action_value",
    "actor_forward",
    "check_config",
    "critic_embed",
    "ddpg_update",
    "encode",
    "fast_elu",
    "heuristic_prior",
    "paired",
    "sac_update",
    "step_fields",
    "td3_update",
    "train_scale",
]

SCALE_FORMAT = "uavopt-rl-scale-checkpoint-v1"


def check_config(cfg: AlgoConfig) -> None:
    """Refuse what the scale trainer does not run (with the field's name)."""
    unsupported = {
        "known_cost with allocation": cfg.objective.known_cost
        and cfg.encoding.allocation is not None,
        "demo": cfg.demos.demo is not None,
        "n_step": cfg.learning.n_step != 1,
        "shaping without known_cost": bool(cfg.objective.shaping) and not cfg.objective.known_cost,
    }
    bad = [k for k, v in unsupported.items() if v]
    if bad:
        raise ConfigError(
            f"{cfg.name}: the scale trainer runs the end-to-end learners without "
            f"{', '.join(bad)} (set {' and '.join(bad)} to their defaults, or use "
            "uavopt train)"
        )


def check_precision(precision: str, device: torch.device) -> None:
    """Refuse a bfloat16 update on a CPU that would emulate it: there it runs
    several times slower than float32 (measured: 6 x), with nothing gained.

    oneDNN runs bfloat16 matmuls natively on CPUs with AVX512-BF16 or AMX, unless its
    instruction sets are capped; :mod:`uavopt.kernels` caps them at AVX2 for numbers
    that reproduce across machines (``ONEDNN_MAX_CPU_ISA=AVX2``), which
    ``UAVOPT_NATIVE_KERNELS=1`` leaves off.

    Raises:
        ConfigError: ``"bfloat16"`` on such a CPU, naming the remedy.
    """
    if precision != "bfloat16" or device.type != "cpu":
        return
    capped = os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper()
    if capped in ("SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX2_VNNI_2"):
        raise ConfigError(
            f"precision=bfloat16 on the CPU with oneDNN capped at {capped} (uavopt pins "
            "the kernels for reproducible numbers): bfloat16 would be emulated, several "
            "times slower than float32; run with UAVOPT_NATIVE_KERNELS=1 (the CPU's own "
            "kernels, numbers that may differ across machines) or precision=float32"
        )
    if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        raise ConfigError(
            "precision=bfloat16: this CPU has no native bfloat16 matmul (AVX512-BF16 or "
            "AMX); it would be emulated, several times slower than float32; use "
            "precision=float32"
        )


def _continuous(dims: Dims, like: torch.Tensor) -> torch.Tensor:
    """``(act_dim,)`` 1 on the continuous entries of an action (flight, shares)."""
    mask = torch.zeros(dims.act_dim, dtype=like.dtype, device=like.device)
    mask[:3] = 1.0
    mask[3 + dims.n_mt + dims.n_mt * dims.n_uav :] = 1.0
    return mask


class _ELU(torch.autograd.Function):
    """ELU with the gradient from its output: ``max(z, exp(min(z, 0)) - 1)``, the
    same function as :func:`torch.nn.functional.elu` up to round-off (about 1e-7;
    ``exp - 1`` where torch evaluates ``expm1``), several times faster where
    torch's CPU kernels of ``expm1`` are not vectorised (AVX-512 builds)."""

    @staticmethod
    def forward(ctx: Any, z: torch.Tensor) -> torch.Tensor:
        y = torch.maximum(z, z.clamp(max=0.0).exp_().sub_(1.0))
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return grad * y.clamp(max=0.0).add_(1.0)  # 1 where z > 0, exp(z) = y + 1 below


def fast_elu(z: torch.Tensor) -> torch.Tensor:
    """:class:`_ELU` (in place without gradient)."""
    if torch.is_grad_enabled() and z.requires_grad:
        return _ELU.apply(z)
    return torch.maximum(z, z.clamp(max=0.0).exp_().sub_(1.0), out=z)


def _tanh(x: torch.Tensor) -> torch.Tensor:
    """tanh; without gradient as ``2 σ(2x) - 1`` (the same up to round-off, faster on
    CPUs where torch's tanh kernel is not vectorised)."""
    if torch.is_grad_enabled() and x.requires_grad:
        return torch.tanh(x)
    return torch.sigmoid(x.mul_(2.0)).mul_(2.0).sub_(1.0)


def encode(enc: Any, pk: Any) -> torch.Tensor:
    """:meth:`rl.han.HANEncoder.forward` of a packed neighbourhood (its parameters,
    row matrices and attention, ``(..., T, dim)``) with :func:`fast_elu` and, in the
    semantic attention without gradient, :func:`_tanh`: the same embeddings up to
    round-off (tested), for the updates and the acting of :mod:`rl.scale`
    (evaluations and saved policies run the encoder's own forward)."""
    n_p, b, t, _k, c = pk.u.shape
    h, d = enc.heads, enc.dim
    m, s_row, a_src = enc._row_matrices(c)
    h_self = enc._self_proj()(pk.self_x)
    _alpha, u_bar, a_self = enc._attend(pk, h_self, s_row, a_src)
    z = torch.baddbmm(a_self.view(n_p, b * t, d), u_bar.view(n_p, b * t, h * c), m)
    z = fast_elu(z).view(n_p, b, t, d)
    if enc.variant == "full":
        w = (_tanh(enc.sem(z)) @ enc.q).mean(-1)  # (P, B)
        ex = (w - w.detach().amax(0)).exp()
        out = ((ex / ex.sum(0))[:, :, None, None] * z).sum(0) + h_self
    elif enc.variant == "no-fusion":
        out = z.mean(0) + h_self
    else:
        out = z[0] + h_self
    return out.reshape(*pk.batch, t, d)


def actor_forward(actor: Any, obs: torch.Tensor) -> torch.Tensor:
    """:meth:`rl.nets.Actor.forward` with :func:`encode` (the same up to round-off)."""
    from .han import local_neighbourhood

    dims, cfg = actor.dims, actor.cfg
    x, batch = obs.reshape(-1, *obs.shape[-2:]), obs.shape[:-2]
    raw = x
    if actor.enc is not None:
        nb = actor.enc.pack(local_neighbourhood(x, dims.n_uav, dims.n_mt, cfg.encoding.attend_all))
        h = encode(actor.enc, nb).squeeze(-2)
        x = torch.cat([h, x], dim=-1) if cfg.networks.han_skip else h
    if cfg.networks.share_params:
        eye = torch.eye(dims.n_uav, dtype=x.dtype, device=x.device)
        x = torch.cat([x, eye.expand(x.shape[0], -1, -1)], dim=-1)
    y = actor.head(x)
    if actor.flight_head is not None:
        y = actor.own_flight(y, raw)
    if actor.mt_head is not None:
        y = actor.per_mt(y, raw)
    if actor.spread is not None:
        y = y + actor.spread
    return y.reshape(*batch, *y.shape[1:])


def critic_embed(critic: Any, prepared: Any) -> torch.Tensor:
    """:meth:`rl.nets.Critic.embed` with :func:`encode` (the same up to round-off)."""
    if critic.enc is None:
        return prepared
    if critic.cfg.networks.han_skip or critic.dims.padded:
        packed, tail = prepared
        return torch.cat([encode(critic.enc, packed).flatten(-2), tail], dim=-1)
    return encode(critic.enc, prepared).flatten(-2)


class ScaleLearner(Learner):
    """:class:`rl.learner.Learner`'s networks, targets, fused Adam optimisers and
    generator, updated by the rule of :data:`UPDATES` (``cfg.update``)."""

    def __init__(
        self,
        cfg: AlgoConfig,
        dims: Dims,
        device: Any = "cpu",
        seed: int = 0,
        precision: str = "float32",
    ) -> None:
        super().__init__(cfg, dims, device, seed)
        #: the update's arithmetic (:attr:`rl.scale_config.ScaleConfig.precision`)
        self.precision = precision
        self._critic_params = list(self.critic.parameters())
        self._quiet = dataclasses.replace(cfg, explore_noise=0.0)
        self._cont = _continuous(dims, torch.zeros((), device=self.device))
        #: the model's slot reward (``known_cost``; set by :class:`ScaleTrainer`)
        self.known: KnownCost | None = None

    def update(self, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One gradient update of the config's rule on a batch of a
        :class:`rl.buffer.StepBuffer`; detached losses. With ``precision``
        ``"bfloat16"`` the losses are computed under :func:`torch.autocast` (the
        output layers in float32, :func:`rl.nets.full_precision`)."""
        if self.precision == "float32":
            return UPDATES[self.cfg.update](self, b)
        with torch.autocast(self.device.type, dtype=torch.bfloat16):
            return UPDATES[self.cfg.update](self, b)

    def critic_in(self, b: dict[str, torch.Tensor], prefix: str = "") -> dict[str, torch.Tensor]:
        """What the critic reads of a batch (the stored fields, as collected)."""
        return {k: b[prefix + k] for k in self.critic_fields}

    @torch.no_grad()
    def explore(
        self, obs: torch.Tensor, sigma: torch.Tensor, eps: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Behaviour actions ``(B, N, act_dim)``: the actor's explore mode (sampled
        offloading and migration) with ``sigma_b · eps`` on the continuous entries of
        scenario ``b`` (``sigma (B,)``; ``eps (B, N, act_dim)`` standard normal, a
        fresh draw when None); SAC samples its own policy."""
        cfg = self.cfg
        if cfg.update == "sac":
            return squash(cfg, self.dims, actor_forward(self.actor, obs), "explore", self.gen)[0]
        pre = actor_forward(self.actor, obs)
        a, _ = squash(self._quiet, self.dims, pre, "explore", self.gen)
        if eps is None:
            noise = torch.randn(a.shape, generator=self.gen, device=a.device, dtype=a.dtype)
        else:
            noise = eps.to(a.dtype).clone()
        return a.add_(noise.mul_(sigma[:, None, None] * self._cont)).clamp_(-1.0, 1.0)

    def _step(self, critic_loss: torch.Tensor, actor_loss: torch.Tensor | None) -> None:
        """Gradients of both losses from their own graphs, then both steps: the
        actor's gradient is taken before the critic moves (it reads the critic
        the target was computed against) and never reaches the critic (autocast
        off: the backward runs each op in its forward's precision anyway)."""
        with torch.autocast(self.device.type, enabled=False):
            if actor_loss is not None:
                self.actor_opt.zero_grad(set_to_none=True)
                actor_loss.backward(inputs=self._actor_params)
            self.critic_opt.zero_grad(set_to_none=True)
            critic_loss.backward(inputs=self._critic_params)
            self.critic_opt.step()
            if actor_loss is not None:
                self.actor_opt.step()

    def polyak(self) -> None:
        """Move the targets towards the online networks by ``tau`` (critic, and
        the actor except for SAC)."""
        with torch.no_grad():
            for tgt, src in self._polyak:
                torch._foreach_lerp_(tgt, src, self.cfg.learning.tau)


def _target(lr: ScaleLearner, b: dict[str, torch.Tensor], a2: torch.Tensor) -> torch.Tensor:
    """``(B, E)`` the target critic's values of the next slot and action ``a2`` (with
    ``lookahead_cost`` plus the known term κ(s', a2))."""
    critic_t = lr.critic_t
    q = critic_t.value(critic_embed(critic_t, critic_t.prepare(lr.critic_in(b, "next_"))), a2)
    if lr.known is not None and lr.cfg.objective.lookahead_cost:
        q = q + lr.known.lookahead(b, "next_", a2, lr.cfg.learning.gamma)[:, None]
    return q


def _bootstrap(
    lr: ScaleLearner, b: dict[str, torch.Tensor], q2: torch.Tensor, a2: torch.Tensor
) -> torch.Tensor:
    """The critic's target: ``r + γ (1 - d) q2``, or with ``known_cost`` (the critic
    learns ``G = Q + C``, the value less the slot's cost part ``-C``)
    ``r + C + γ (1 - d) (-C(s', a2) + q2)``: the slot's penalties (as the learner's
    reward charged them, curriculum included) and the next slot's exact cost of
    ``a2`` (all times ``reward_scale``)."""
    discount = lr.cfg.learning.gamma * (1.0 - b["terminated"])
    if lr.known is None:
        return b["reward"] + discount * q2
    known_next = lr.known.reward(b, "next_", a2)
    if lr.known.shaping:  # the next slot's placement term, known as its cost is
        known_next = known_next + lr.known.shaping_term(b, "next_", a2)
    y = b["reward"] - b["cost_reward"] + discount * (known_next + q2)
    if lr.cfg.objective.lookahead_cost:  # the network learns G - κ(s, a)
        y = y - lr.known.lookahead(b, "", b["action"], lr.cfg.learning.gamma)
    return y


def _slot_reward(lr: ScaleLearner, b: dict[str, torch.Tensor], a: torch.Tensor) -> Any:
    """What the actor adds to its critic's value: with ``known_cost`` the cost part
    ``-C̃`` of the slot's relaxed decision (differentiable in ``a``), else 0."""
    if lr.known is None:
        return 0.0
    r = lr.known.relaxed_reward(b, a)
    if lr.known.shaping:
        r = r + lr.known.shaping_term(b, "", a)
    if lr.cfg.objective.lookahead_cost:
        r = r + lr.known.lookahead(b, "", a, lr.cfg.learning.gamma)
    return r


@torch.no_grad()
def action_value(
    lr: ScaleLearner, b: dict[str, torch.Tensor], a: torch.Tensor, base: torch.Tensor | None = None
) -> torch.Tensor:
    """``(B,)`` the critic's Q(s, a) (its first twin) of a batch's slots, in the
    learner's reward units: with ``known_cost`` its network's value plus the known
    terms it stands beside (κ(s, a) with ``lookahead_cost``, the slot's exact
    cost part, and with ``shaping`` the placement term F(s, a) and the potential
    κ Φ(s), which make the shaped value the unshaped one). With ``known_cost`` and
    ``base``, the value the actor's gradient follows: the network reads the
    migration and share entries of ``base`` (the actor's loss detaches them,
    :func:`_critic_action`), the exact cost those of ``a``."""
    critic = lr.critic
    seen = a if lr.known is None or base is None else _with_allocation(lr, a, base)
    x = critic_embed(critic, critic.prepare(lr.critic_in(b)))
    q = critic.value(x, seen, members=1)[..., 0]
    if lr.known is not None:
        q = q + lr.known.reward(b, "", a)
        if lr.cfg.objective.lookahead_cost:
            q = q + lr.known.lookahead(b, "", a, lr.cfg.learning.gamma)
        if lr.known.shaping:  # Q = Q_shaped + κ Φ(s) (potential-based shaping)
            q = q + lr.known.placement_value(b, "", a)
    return q


def _critic_action(lr: ScaleLearner, a: torch.Tensor) -> torch.Tensor:
    """The action the actor's loss hands its critic: with ``known_cost`` its
    migration and share entries detached, as they act on the slot's own cost
    alone, whose gradient is the model's (:meth:`KnownCost.relaxed_reward`); the
    critic's slope in them is noise (flight and offloading keep it: the flight
    acts on later slots, the offloading on the slot's δ_th penalty)."""
    return a if lr.known is None else _with_allocation(lr, a, a.detach())


def _with_allocation(lr: ScaleLearner, a: torch.Tensor, alloc: torch.Tensor) -> torch.Tensor:
    """``a``'s flight and offloading entries with ``alloc``'s migration and share
    entries (everything from the layout's migration block on)."""
    start = lr.known.layout.slices["migrate"].start
    return torch.cat([a[..., :start], alloc[..., start:]], dim=-1)


@dataclass
class KnownCost:
    """The cost part ``-reward_scale · C`` of a slot's reward, for
    ``ObjectiveConfig.known_cost``: the exact (executed) one of the critic's target and
    the relaxed one of the actor's loss, both from the model state the buffer keeps
    (:data:`SIM_KEYS`); the penalties stay with the critic."""

    sc: Scenario
    layout: Any
    reward_scale: float
    dims: Dims
    #: ``ObjectiveConfig.known_penalty_width`` (0: the δ_th penalty stays with the critic)
    penalty_width: float = 0.0
    #: ``ObjectiveConfig.shaping`` κ of the placement term :meth:`shaping_term` (0: none)
    shaping: float = 0.0
    #: ``LearningConfig.gamma``, the discount of the placement term
    gamma: float = 0.99

    @classmethod
    def of(cls, cfg: AlgoConfig, sc: Scenario, scfg: ScaleConfig, dims: Dims) -> "KnownCost":
        """The known part of a ``known_cost`` run (its decoding, reward scale and
        smooth-penalty width)."""
        layout = layout_of(sc.n_uav, sc.n_mt, cfg)
        return cls(
            sc,
            layout,
            scfg.reward_scale,
            dims,
            cfg.objective.known_penalty_width,
            cfg.objective.shaping,
            cfg.learning.gamma,
        )

    def known(self, cost: Any, similarity: Any) -> Any:
        """``-reward_scale (C + P̃)``: the slot's cost and, with ``penalty_width``,
        the smooth δ_th penalty :func:`uavopt.env.relaxed_cost.smooth_semantic_penalty`
        of its similarity."""
        from uavopt.env.relaxed_cost import smooth_semantic_penalty

        out = cost
        if self.penalty_width > 0:
            out = out + smooth_semantic_penalty(self.sc, similarity, self.penalty_width)
        return -self.reward_scale * out

    def state(self, b: dict[str, torch.Tensor], prefix: str) -> Any:
        """The batch's :class:`uavopt.State` (float64; MT motion and ``t`` zero,
        which no slot cost reads)."""
        from uavopt import State

        get = {k: b[prefix + "sim_" + k].double() for k in SIM_KEYS}
        zeros = torch.zeros_like(get["task_bits"])
        t = torch.zeros(zeros.shape[:-1], dtype=torch.int64, device=zeros.device)
        return State(mt_vel=zeros, mt_heading=zeros, mt_heading_mean=zeros, t=t, **get)

    @torch.no_grad()
    def reward(self, b: dict[str, torch.Tensor], prefix: str, a: torch.Tensor) -> torch.Tensor:
        """``(B,)`` the executed decision's known part :meth:`known` (SPEC §9)."""
        from uavopt import evaluate_slot
        from uavopt.channel import channel_state
        from uavopt.env.actions import decode_actions

        st = self.state(b, prefix)
        ch = channel_state(self.sc, st.uav_pos, st.mt_pos)
        act = self.dims.to_env(a).double().clamp(-1.0, 1.0)
        m = evaluate_slot(self.sc, st, decode_actions(self.sc, st, act, ch, self.layout))
        return self.known(m.cost, m.similarity).float()

    def relaxed_reward(self, b: dict[str, torch.Tensor], a: torch.Tensor) -> torch.Tensor:
        """``(B,)`` :meth:`known` of the relaxed decision: its slot cost
        (:func:`uavopt.env.relaxed_cost.relaxed_slot_cost`, and the smooth penalty of
        its similarity), the squashed migration entries ``2 p - 1`` read back as the
        probabilities ``p`` they are."""
        from uavopt.channel import channel_state
        from uavopt.env.actions import relaxed_actions
        from uavopt.env.relaxed_cost import relaxed_similarity, relaxed_slot_cost

        st = self.state(b, "")
        ch = channel_state(self.sc, st.uav_pos, st.mt_pos)
        rd = relaxed_actions(self.sc, st, self._relaxable(a), ch, tau=1.0, layout=self.layout)
        sim = relaxed_similarity(self.sc, rd, ch) if self.penalty_width > 0 else None
        return self.known(relaxed_slot_cost(self.sc, st, rd, ch), sim).float()

    def _relaxable(self, a: torch.Tensor) -> torch.Tensor:
        """Environment actions with the squashed migration entries ``2 p - 1`` as the
        log-probabilities ``log p`` :func:`relaxed_actions` reads as logits."""
        act = self.dims.to_env(a)
        sl = self.layout.slices["migrate"]
        logp = ((act[..., sl] + 1.0) * 0.5).clamp_min(1e-8).log()
        return torch.cat([act[..., : sl.start], logp, act[..., sl.stop :]], dim=-1)

    def potential(self, uav_pos: torch.Tensor, mt_pos: torch.Tensor) -> torch.Tensor:
        """``(B,)`` Φ = δ̄: the mean over MTs of the similarity of each MT's best
        covering UAV at these positions (0 for an MT none covers; SPEC §5), as
        :func:`rl.train.placement_potential` (torch, differentiable in the UAV
        positions inside the coverage)."""
        from uavopt.channel import channel_state

        return self._potential_of(channel_state(self.sc, uav_pos, mt_pos))

    def _potential_of(self, ch: Any) -> torch.Tensor:
        """:meth:`potential` of a channel state already computed."""
        from uavopt import abg_similarity

        sim = abg_similarity(self.sc, ch.sinr)
        return torch.where(ch.cover, sim, torch.zeros_like(sim)).amax(-2).mean(-1)

    def _flown(self, b: dict[str, torch.Tensor], prefix: str, a: torch.Tensor) -> tuple:
        """``(state, relaxable action, channel, positions)``: the batch's state, its
        channel, and the UAV positions ``a``'s flight leads to (the model's
        kinematics, :func:`uavopt.mobility.fly`; differentiable in the flight)."""
        from uavopt.channel import channel_state
        from uavopt.env.actions import relaxed_actions
        from uavopt.mobility import clip_to_box, fly

        sc = self.sc
        st = self.state(b, prefix)
        act = self._relaxable(a)
        ch = channel_state(sc, st.uav_pos, st.mt_pos)
        rd = relaxed_actions(sc, st, act, ch, tau=1.0, layout=self.layout)
        pos = clip_to_box(sc, fly(sc, st.uav_pos, rd.speed, rd.heading, rd.pitch))
        return st, act, ch, pos

    def _placement(
        self, b: dict[str, torch.Tensor], prefix: str, a: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Φ(s), Φ(s ⊕ a))``, the MTs where they are in ``s``."""
        st, _act, ch, pos = self._flown(b, prefix, a)
        return self._potential_of(ch), self.potential(pos, st.mt_pos)

    def shaping_term(
        self, b: dict[str, torch.Tensor], prefix: str, a: torch.Tensor
    ) -> torch.Tensor:
        """``(B,)`` F(s, a) = ``reward_scale κ (γ Φ(s ⊕ a) - Φ(s))`` (``shaping`` with
        ``known_cost``): the change of :meth:`potential` the action's flight makes,
        the MTs where they are in ``s``, differentiable in the flight entries."""
        now, moved = self._placement(b, prefix, a)
        return (self.reward_scale * self.shaping * (self.gamma * moved - now)).float()

    def placement_value(
        self, b: dict[str, torch.Tensor], prefix: str, a: torch.Tensor
    ) -> torch.Tensor:
        """``(B,)`` F(s, a) + ``reward_scale κ Φ(s)`` = ``reward_scale κ γ Φ(s ⊕ a)``:
        what makes a shaped value the unshaped one (potential-based shaping,
        :func:`action_value`)."""
        _now, moved = self._placement(b, prefix, a)
        return (self.reward_scale * self.shaping * self.gamma * moved).float()

    def lookahead(
        self, b: dict[str, torch.Tensor], prefix: str, a: torch.Tensor, gamma: float
    ) -> torch.Tensor:
        """``(B,)`` κ(s, a) = ``-γ reward_scale C̃(s ⊕ a, a)`` (``lookahead_cost``): the
        relaxed cost of ``a``'s allocation (detached) at the positions its flight
        leads to, the slot's MTs and tasks, without flight energy; differentiable
        in the flight entries."""
        from uavopt.channel import channel_state
        from uavopt.env.actions import relaxed_actions
        from uavopt.env.relaxed_cost import relaxed_slot_cost

        sc = self.sc
        st, act, _ch, pos = self._flown(b, prefix, a)
        moved = st.replace(uav_pos=pos)
        ch2 = channel_state(sc, pos, st.mt_pos)
        # the UAV-UAV links from positions without gradient: their distance matrix's
        # zero diagonal has an infinite derivative (and migration is held fixed)
        a2a = channel_state(sc, pos.detach(), st.mt_pos)
        ch2 = ch2._replace(d_uav=a2a.d_uav, links=a2a.links, gain_a2a=a2a.gain_a2a,
                           sinr_a2a=a2a.sinr_a2a)  # fmt: skip
        alloc = act.detach()
        rd2 = relaxed_actions(sc, moved, alloc, ch2, tau=1.0, layout=self.layout)
        rd2 = rd2._replace(speed=torch.zeros_like(rd2.speed))
        return (-gamma * self.reward_scale * relaxed_slot_cost(sc, moved, rd2, ch2)).float()


def read_run(run: str | Path) -> tuple[AlgoConfig, Scenario, ScaleConfig, int, dict[str, Any]]:
    """``(config, scenario, scale config, seed, checkpoint)`` of a scale run folder
    (its ``checkpoint.pt``; the benchmarks that read a trained run).

    Raises:
        FileNotFoundError: the folder holds no ``checkpoint.pt``.
    """
    ckpt = Path(run) / "checkpoint.pt"
    if not ckpt.is_file():
        raise FileNotFoundError(f"{run} holds no checkpoint.pt (a uavopt train-scale run folder)")
    s = torch.load(ckpt, map_location="cpu", weights_only=False)
    ident = s["identity"]
    scale = {**ident["scale"], "eval_seeds": tuple(ident["scale"]["eval_seeds"])}
    cfg = AlgoConfig.from_dict(ident["algo"])
    return cfg, Scenario(**ident["scenario"]), ScaleConfig(**scale), int(ident["seed"]), s


def _preact_penalty(
    cfg: AlgoConfig, pre: torch.Tensor, out: dict[str, torch.Tensor]
) -> torch.Tensor | float:
    """``preact_penalty`` × the batch mean of Σ pre² over agents and action entries
    (the deterministic actor's pre-activations ``pre (B, N, act_dim)``), logged as
    ``preact``; 0 when the weight is 0 (nothing computed)."""
    if cfg.learning.preact_penalty <= 0:
        return 0.0
    sq = pre.pow(2).flatten(1).sum(-1).mean()
    out["preact"] = sq.detach()
    return cfg.learning.preact_penalty * sq


def _flight_smoothness(
    lr: ScaleLearner, b: dict[str, torch.Tensor], pre: torch.Tensor, out: dict[str, torch.Tensor]
) -> torch.Tensor | float:
    """``flight_smoothness`` × the batch mean of ``Σ_n ||f_n(o) - f_n(o')||²``, ``f``
    the tanh of the actor's flight pre-activations (its deterministic flight; SAC:
    its mean's) at the slot's observation ``o`` (``pre``, from the actor's loss)
    and at the next slot's ``o'``, logged as ``smooth``; 0 when the weight is 0."""
    if lr.cfg.learning.flight_smoothness <= 0:
        return 0.0
    fl = slice(0, 3)  # the flight entries lead every agent's action (rl.nets.squash)
    nxt = actor_forward(lr.actor, b["next_obs"])
    d = (torch.tanh(nxt[..., fl]) - torch.tanh(pre[..., fl])).pow(2).flatten(1).sum(-1).mean()
    out["smooth"] = d.detach()
    return lr.cfg.learning.flight_smoothness * d


def _deterministic_actor_loss(
    lr: ScaleLearner,
    b: dict[str, torch.Tensor],
    x: torch.Tensor,
    out: dict[str, torch.Tensor],
    members: int | None,
) -> torch.Tensor:
    """TD3's and DDPG's actor loss: ``-Q(s, π(o))`` through the relaxed actions on the
    critic's embedding ``x`` (detached; ``members = 1``: TD3 reads Q_1 alone), logged
    as ``actor_loss``, plus :func:`_preact_penalty`."""
    pre = actor_forward(lr.actor, b["obs"])
    a, _ = squash(lr.cfg, lr.dims, pre, "train", lr.gen)
    value = lr.critic.value(x.detach(), _critic_action(lr, a), members=members)[..., 0]
    loss = -(value + _slot_reward(lr, b, a)).mean()
    out["actor_loss"] = loss.detach()
    return loss + _preact_penalty(lr.cfg, pre, out) + _flight_smoothness(lr, b, pre, out)


def td3_update(lr: ScaleLearner, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """TD3 (twin critics, target policy smoothing, delayed actor and targets).

    ``y = r + γ (1 - d) min_e Q'_e(s', clip(π'(o') + ε))``; both twins regress on
    ``y`` from one stacked head on one embedding of ``s``; every ``policy_delay``
    updates the actors ascend ``Q_1(s, π(o))`` through their relaxed actions (that
    embedding, detached) and the targets move by ``tau``."""
    cfg, dims, gen, critic = lr.cfg, lr.dims, lr.gen, lr.critic
    with torch.no_grad():
        a2, _ = squash(cfg, dims, actor_forward(lr.actor_t, b["next_obs"]), "target", gen)
        y = _bootstrap(lr, b, _target(lr, b, a2).amin(-1), a2)
    x = critic_embed(critic, critic.prepare(lr.critic_in(b)))
    q = critic.value(x, b["action"])
    critic_loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
    lr.updates += 1
    out = {"critic_loss": critic_loss.detach(), "q": q.detach().mean()}
    actor_loss = None
    if lr.updates % cfg.learning.policy_delay == 0:
        actor_loss = _deterministic_actor_loss(lr, b, x, out, members=1)
    lr._step(critic_loss, actor_loss)
    if actor_loss is not None:
        lr.polyak()
    return out


def ddpg_update(lr: ScaleLearner, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """DDPG (one critic, the target actor's relaxed action without smoothing, the
    actor and targets every ``policy_delay`` updates, 1 in MADDPG)."""
    cfg, dims, gen, critic = lr.cfg, lr.dims, lr.gen, lr.critic
    with torch.no_grad():
        a2, _ = squash(cfg, dims, actor_forward(lr.actor_t, b["next_obs"]), "train", gen)
        y = _bootstrap(lr, b, _target(lr, b, a2)[..., 0], a2)
    x = critic_embed(critic, critic.prepare(lr.critic_in(b)))
    q = critic.value(x, b["action"])
    critic_loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
    lr.updates += 1
    out = {"critic_loss": critic_loss.detach(), "q": q.detach().mean()}
    actor_loss = None
    if lr.updates % cfg.learning.policy_delay == 0:
        actor_loss = _deterministic_actor_loss(lr, b, x, out, members=None)
    lr._step(critic_loss, actor_loss)
    if actor_loss is not None:
        lr.polyak()
    return out


def sac_update(lr: ScaleLearner, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """SAC (twin critics, the online actor's sample and ``- α log π`` in the target,
    the actor on ``min_e Q_e - α log π``, the temperature towards its target
    entropy, the critic's target every update)."""
    cfg, dims, gen, critic = lr.cfg, lr.dims, lr.gen, lr.critic
    alpha = lr.log_alpha.detach().exp()
    with torch.no_grad():
        a2, logp2 = squash(cfg, dims, actor_forward(lr.actor, b["next_obs"]), "train", gen)
        y = _bootstrap(lr, b, _target(lr, b, a2).amin(-1) - alpha * logp2.sum(-1), a2)
    x = critic_embed(critic, critic.prepare(lr.critic_in(b)))
    q = critic.value(x, b["action"])
    critic_loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
    lr.updates += 1
    out = {"critic_loss": critic_loss.detach(), "q": q.detach().mean()}
    actor_loss = logp = None
    if lr.updates % cfg.learning.policy_delay == 0:
        pre = actor_forward(lr.actor, b["obs"])
        a, logp = squash(cfg, dims, pre, "train", gen)
        objective = critic.value(x.detach(), _critic_action(lr, a)).amin(-1) - alpha * logp.sum(-1)
        objective = objective + _slot_reward(lr, b, a)
        actor_loss = -objective.mean()
        out["actor_loss"] = actor_loss.detach()
        actor_loss = actor_loss + _flight_smoothness(lr, b, pre, out)
    lr._step(critic_loss, actor_loss)
    if logp is not None and cfg.learning.learn_alpha:
        alpha_loss = -(lr.log_alpha * (logp.detach() + lr.target_entropy)).mean()
        lr.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        lr.alpha_opt.step()
        out["alpha"] = alpha
    lr.polyak()
    return out


#: One update function per rule (``AlgoConfig.update``).
UPDATES = {"td3": td3_update, "ddpg": ddpg_update, "sac": sac_update}


def step_fields(cfg: AlgoConfig, dims: Dims) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    """The fields of a slot's output the buffer keeps: the observation (actors)
    and what the critic reads (the graph for HAN critics, the global state)."""
    from uavopt.env.observe import graph_spec

    f32 = torch.float32
    out: dict[str, tuple[tuple[int, ...], torch.dtype]] = {"obs": ((dims.n_uav, dims.obs_dim), f32)}
    if cfg.networks.encoder == "han":
        kinds = {"float": f32, "bool": torch.bool}
        spec = graph_spec(dims.n_uav, dims.n_mt)
        out.update({k: (spec[k][0], kinds[spec[k][1]]) for k in GRAPH_FIELDS})
    if cfg.networks.encoder != "han" or cfg.networks.han_skip:
        out["state"] = ((dims.state_dim,), f32)
    if cfg.objective.known_cost:
        n, m = dims.n_uav, dims.n_mt
        shapes = {"uav_pos": (n, 3), "mt_pos": (m, 3), "task_bits": (m,), "battery": (n,)}
        out.update({"sim_" + k: (shapes[k], f32) for k in SIM_KEYS})
    return out


#: the model state a ``known_cost`` buffer keeps of each slot (as ``sim_<key>``)
SIM_KEYS = ("uav_pos", "mt_pos", "task_bits", "battery")


def extra_fields(
    dims: Dims, cfg: AlgoConfig | None = None
) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    """What follows a slot's output in a transition: the executed action, the
    learner's reward, the termination flag and, with ``known_cost``, the reward's
    cost part ``cost_reward`` (``-reward_scale · C``)."""
    f32 = torch.float32
    out = {
        "action": ((dims.n_uav, dims.act_dim), f32),
        "reward": ((), f32),
        "terminated": ((), f32),
    }
    if cfg is not None and cfg.objective.known_cost:
        out["cost_reward"] = ((), f32)
    return out


def _fields_of(out: Any, names: dict[str, Any], sim: Any = None) -> dict[str, torch.Tensor]:
    """A torch environment's :class:`~uavopt.env.EnvOutput` (and its model state
    ``sim`` for the ``sim_`` fields) as the buffer's fields (float32 and bool, on
    the environment's device: no copy through numpy)."""
    d: dict[str, torch.Tensor] = {}
    for k in names:
        if k.startswith("sim_"):
            d[k] = getattr(sim, k[4:]).float()
            continue
        v = out.obs if k == "obs" else out.state if k == "state" else getattr(out.graph, k)
        d[k] = v.float() if v.is_floating_point() else v
    return d


def paired(rows: list[dict[str, float]], ref: list[dict[str, float]]) -> dict[str, float]:
    """Means of an evaluation's episodes and their per-seed differences against the
    reference's episodes on the same seeds: ``d_return`` (its 95 % t-interval half
    width ``d_return_ci95``), ``d_cost`` (Σ C, lower is better), ``wins`` and
    ``losses`` (episodes whose return is above, below the reference's) and the
    two-sided sign test's ``p_sign`` (ties dropped)."""
    from scipy import stats

    from uavopt.rollout import ci95

    by_seed = {r["seed"]: r for r in ref}
    if sorted(by_seed) != sorted(r["seed"] for r in rows):
        raise ValueError("an evaluation and its reference must cover the same seeds")
    d = np.array([r["return"] - by_seed[r["seed"]]["return"] for r in rows])
    dc = np.array([r["cost"] - by_seed[r["seed"]]["cost"] for r in rows])
    wins, losses = int((d > 0).sum()), int((d < 0).sum())
    p = stats.binomtest(wins, wins + losses).pvalue if wins + losses else 1.0
    keys = ("return", "cost", "similarity", "sem_ok", "violations", "v_semantic", "v_collision")
    out = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    out.update(
        {f"ref_{k}": float(np.mean([r[k] for r in ref])) for k in ("return", "cost", "v_semantic")}
    )
    d_ci = ci95(d) if len(d) > 1 else float("nan")
    out.update(d_return=float(d.mean()), d_return_ci95=d_ci, d_cost=float(dc.mean()))
    out.update(wins=wins, losses=losses, p_sign=float(p))
    return out


@dataclass
class ScaleResult:
    """Where a scale run wrote its files, its counters and its evaluations."""

    out: Path
    policy: Path
    env_steps: int
    updates: int
    samples: int
    wall_s: float
    last: dict[str, Any]
    best: dict[str, Any]


def _plot(
    path: Path, rows: list[dict[str, Any]], best: dict[str, Any], title: str, reference: str
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    x = [r["env_steps"] for r in rows]
    ax.plot(x, [r["return"] for r in rows], "o-", ms=3, label="policy (evaluation seeds)")
    ax.plot(x, [r["ref_return"] for r in rows], "--", color="0.4", label=reference)
    if best:
        ax.plot([best["env_steps"]], [best["return"]], "*", ms=12, color="C3", label="best.pt")
    ax.set(xlabel="environment transitions", ylabel="evaluation return Σ r(t)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


class ScaleTrainer:
    """One scale run: B torch environments, a :class:`rl.buffer.StepBuffer`, a
    :class:`ScaleLearner`, evaluations paired against the reference, and the run
    folder's files (see the module doc).

    :meth:`start` resets or resumes; :meth:`run` trains to ``steps``. Each
    iteration: actions (warm-up draws, then :meth:`ScaleLearner.explore`), one step
    of the B environments (on ``device``), one buffer row, ``updates_per_iter``
    updates once the warm-up is over.
    """

    #: the learner's losses in ``train.csv`` (the last update's before an episode ends)
    LOSS_KEYS: tuple[str, ...] = ("critic_loss", "q", "actor_loss", "alpha")

    def __init__(
        self,
        cfg: AlgoConfig,
        sc: Scenario,
        seed: int,
        scfg: ScaleConfig,
        out: str | Path,
        meta: dict[str, Any] | None = None,
    ) -> None:
        from .train import HybridEnv, dims_of

        check_config(cfg)
        self.cfg, self.sc, self.seed, self.scfg = cfg, sc, int(seed), scfg
        self.meta = dict(meta or {})
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        if scfg.threads:
            torch.set_num_threads(scfg.threads)
        self.device = torch.device(scfg.device)
        check_precision(scfg.precision, self.device)
        self.dims = dims_of(sc, cfg)
        self.b = b = scfg.num_envs
        self.horizon = sc.horizon if scfg.horizon is None else scfg.horizon
        hybrid = cfg.encoding.allocation is not None  # the shares (or more) from a solver
        self.env = (HybridEnv if hybrid else BatchedEnv)(
            sc,
            num_envs=b,
            seed=self.seed,
            device=self.device,
            horizon=self.horizon,
            layout=layout_of(sc.n_uav, sc.n_mt, cfg),
            all_mts=cfg.encoding.observe_all,
        )
        if hybrid:
            self.env.allocation = cfg.encoding.allocation
            self.env.slot_completion = cfg.encoding.slot_completion
        self.total_iters = math.ceil(scfg.steps / b)
        self._build()
        self.ckpt = self.out / "checkpoint.pt"
        self.identity = self._identity()
        # the run's state (all of it in a checkpoint)
        self.it, self.wall = 0, 0.0
        self.train_rows: list[dict[str, Any]] = []
        self.eval_rows: list[dict[str, Any]] = []
        self.reference: list[dict[str, float]] = []
        self.last_loss: dict[str, float] = {}
        self.cur: dict[str, torch.Tensor] = {}
        self.sigma = torch.zeros(b, device=self.device)
        #: the correlated exploration noise's state (``noise_correlation``)
        self.eps: torch.Tensor | None = None
        self.episode = self._zeros()
        self.t0 = time.perf_counter()
        self.resumed_at = (0, 0, self.t0)  # (iteration, samples, time) this process began

    def _build(self) -> None:
        """The learner, the fields kept of each slot and the replay buffer."""
        cfg, scfg, b = self.cfg, self.scfg, self.b
        if cfg.update not in UPDATES:
            raise ConfigError(
                f"{cfg.name}: update={cfg.update!r} is on-policy; rl.ppo.PPOTrainer runs it"
            )
        self.learner = ScaleLearner(cfg, self.dims, self.device, self.seed, scfg.precision)
        if cfg.objective.known_cost:
            self.learner.known = KnownCost.of(cfg, self.sc, scfg, self.dims)
        self.fields = step_fields(cfg, self.dims)
        capacity = min(cfg.learning.buffer_size, max(scfg.steps, b) + b)
        self.buffer = StepBuffer(
            capacity, b, self.fields, extra_fields(self.dims, cfg), self.horizon, self.device
        )
        wraps = self.total_iters > self.buffer.rows
        if wraps and scfg.checkpoint_every > self.buffer.capacity - b:
            # the replay log takes each row once, before the ring overwrites it
            raise ConfigError(
                f"checkpoint_every={scfg.checkpoint_every} must be at most the replay "
                f"capacity less one row ({self.buffer.capacity - b} transitions) when "
                "the run is longer than the buffer"
            )

    # -- identity, state, records --------------------------------------------------

    def _identity(self) -> dict[str, Any]:
        scale = {k: v for k, v in dataclasses.asdict(self.scfg).items() if k not in FREE_FIELDS}
        identity = {
            "algo": self.cfg.to_dict(),
            "scenario": self.sc.to_dict(),
            "seed": self.seed,
            "scale": scale,
        }
        return json.loads(json.dumps(identity))

    def _zeros(self) -> dict[str, torch.Tensor]:
        keys = ("return", "learn_return", "cost", "similarity", "sem_ok", "collisions")
        return {k: torch.zeros(self.b, dtype=torch.float64, device=self.device) for k in keys}

    def _draw_sigma(self) -> None:
        lo, hi = self.scfg.noise_min, self.scfg.noise_max
        u = torch.rand(self.b, generator=self.learner.gen, device=self.device)
        self.sigma = lo + (hi - lo) * u

    def start(self, resume: bool = True) -> None:
        """Reset (the reference's episodes evaluated once), or continue from
        ``checkpoint.pt`` when ``resume`` and it exists (it must be this run's)."""
        if resume and self.ckpt.exists():
            self._load()
            return
        self.ckpt.unlink(missing_ok=True)  # a fresh run: the log restarts at row 0
        from uavopt.policies import POLICIES

        self.reference = evaluate_policy(
            self.sc,
            POLICIES[self.scfg.reference],
            list(self.scfg.eval_seeds),
            self.scfg.eval_horizon,
        )
        write_csv(self.out / "reference.csv", self.reference)
        self.cur = _fields_of(self.env.reset(), self.fields, self.env.state)
        self._draw_sigma()

    def _load(self) -> None:
        s = self._read_checkpoint()
        self.buffer.load_log(self.out / "replay", s["rows"], s["finals"])
        self._restore(s)

    def _read_checkpoint(self) -> dict[str, Any]:
        """``checkpoint.pt``, checked to be a readable checkpoint of this run."""
        try:
            s = torch.load(self.ckpt, map_location=self.device, weights_only=False)
        except Exception as exc:  # truncated or overwritten: torch raises many kinds
            raise ValueError(
                f"{self.ckpt} cannot be read ({type(exc).__name__}); rerun with --fresh "
                "to start this run again, or use another --out"
            ) from None
        if not isinstance(s, dict) or s.get("format") != SCALE_FORMAT:
            raise ValueError(f"{self.ckpt} is not a {SCALE_FORMAT} file (use another --out)")
        parts = {"algo": AlgoConfig, "scale": ScaleConfig}
        if with_added_fields(s["identity"], self.identity, parts) != self.identity:
            raise ValueError(
                f"{self.ckpt} belongs to another run (algorithm, scenario, seed or scale "
                "settings differ); use another --out, or --fresh to start it again"
            )
        return s

    def _restore(self, s: dict[str, Any]) -> None:
        """The learner, environments, counters and logs of a checkpoint."""
        self.learner.load_state_dict(s["learner"])
        self.cur = _fields_of(self.env.load_state_dict(s["env"]), self.fields, self.env.state)
        self.it, self.wall = s["iteration"], s["wall_s"]
        self.train_rows, self.eval_rows = s["train_rows"], s["eval_rows"]
        self.reference, self.last_loss = s["reference"], s["last_loss"]
        self.sigma = s["sigma"].to(self.device)
        eps = s.get("eps")
        self.eps = None if eps is None else eps.to(self.device)
        self.episode = {k: v.to(self.device) for k, v in s["episode"].items()}

    def checkpoint(self) -> None:
        """The replay log's new rows, then the rest of the run's state, atomically
        (a checkpoint names the log rows it covers), and ``policy.pt``."""
        self.buffer.save_log(self.out / "replay")
        state = {
            **self._state(),
            "rows": self.buffer.added,
            "finals": self.buffer.finals_added,
        }
        self._save(state)

    def _state(self) -> dict[str, Any]:
        """What every checkpoint holds besides the data (the replay log's rows)."""
        return {
            "format": SCALE_FORMAT,
            "identity": self.identity,
            "learner": self.learner.state_dict(),
            "env": self.env.state_dict(),
            "iteration": self.it,
            "wall_s": self.wall_s(),
            "train_rows": self.train_rows,
            "eval_rows": self.eval_rows,
            "reference": self.reference,
            "last_loss": self.last_loss,
            "sigma": self.sigma.cpu(),
            "eps": None if self.eps is None else self.eps.cpu(),
            "episode": {k: v.cpu() for k, v in self.episode.items()},
        }

    def _save(self, state: dict[str, Any]) -> None:
        """``checkpoint.pt`` (atomic), ``train.csv`` and ``policy.pt``."""
        atomic_torch_save(state, self.ckpt)
        if self.train_rows:
            write_csv(self.out / "train.csv", self.train_rows)
        save_policy(
            self.out / "policy.pt",
            self.learner.actor,
            self.cfg,
            self.dims,
            self.record(last=self.eval_rows[-1] if self.eval_rows else None),
        )
        note_saved("checkpoint", self.ckpt, f"a checkpoint at {self.it * self.b} transitions")

    def wall_s(self) -> float:
        """[s] the run's wall clock, over every process that ran it."""
        return self.wall + time.perf_counter() - self.t0

    def samples(self) -> int:
        """Learner samples so far (batch size times updates)."""
        return self.learner.updates * self.cfg.learning.batch_size

    def record(self, **extra: Any) -> dict[str, Any]:
        """The record saved with a policy and in ``record.json``."""
        return {
            "algo": self.cfg.name,
            "preset": self.cfg.preset,
            "recipe": "scale",
            "heuristic_prior": heuristic_prior(self.cfg),
            "scenario": self.sc.name,
            "seed": self.seed,
            "env_steps": self.it * self.b,
            "updates": self.learner.updates,
            "samples": self.samples(),
            "wall_s": round(self.wall_s(), 1),
            "scale": dataclasses.asdict(self.scfg),
            **self.meta,
            **extra,
        }

    def best(self) -> dict[str, Any]:
        """The best evaluation so far (highest mean return; the earliest of ties)."""
        best: dict[str, Any] = {}
        for row in self.eval_rows:
            if not best or row["return"] > best["return"]:
                best = row
        return best

    # -- one iteration -------------------------------------------------------------

    def learn_reward(self, m: Any) -> torch.Tensor:
        """``(B,)`` the learner's reward of a slot's metrics: the curriculum's
        penalty (its δ_th or its weight at this transition), times
        ``reward_scale``."""
        s, sc = self.scfg, self.sc
        frac = min(1.0, self.it * self.b / s.curriculum_steps)
        penalty = m.penalty
        if s.curriculum == "penalty":
            penalty = penalty * (s.curriculum_start + (1.0 - s.curriculum_start) * frac)
        elif s.curriculum == "delta_th":
            th = s.curriculum_start + (sc.delta_th - s.curriculum_start) * frac
            miss_now = (m.similarity < th).to(penalty.dtype)
            penalty = penalty + sc.pen_semantic * (miss_now - m.violations["semantic"])
        return (s.reward_scale * (-m.cost - penalty)).float()

    def iterate(self) -> bool:
        """One iteration: :meth:`collect`, then :meth:`learn` once the warm-up is over,
        then the episodes' ``train.csv`` row where they ended; whether they did."""
        ended = self.collect()
        self.learn(log=ended or self.it % 20 == 0)
        if ended:
            self.end_episode()
        return ended

    def collect(self) -> bool:
        """One step of the B environments with the behaviour actions and its buffer
        row; whether it ended the episodes."""
        lr, b = self.learner, self.b
        if self.it * b < self.scfg.warmup:
            a = warmup_actions(self.cfg, self.dims, b, lr.gen)
        else:
            a = lr.explore(self.cur["obs"], self.sigma, self._next_eps())
        out, reward, terminated, _trunc, info = self.env.step(self.dims.to_env(a))
        m = info["metrics"]
        r = self.learn_reward(m)
        ended = "final" in info
        final = _fields_of(info["final"], self.fields, info["final_state"]) if ended else None
        extra = {"action": a, "reward": r, "terminated": terminated.float()}
        if self.cfg.objective.known_cost:
            extra["cost_reward"] = self.learner.known.known(m.cost, m.similarity).float()
        self.buffer.add(self.cur, extra, final)
        self._tally(reward, r, m)
        self.cur = _fields_of(out, self.fields, self.env.state)
        self.it += 1
        return ended

    def _next_eps(self) -> torch.Tensor | None:
        """The exploration noise's standard-normal draw ``(B, N, act_dim)`` for this
        slot with ``noise_correlation`` ρ > 0: ``ρ eps + sqrt(1 - ρ²) z`` (AR(1),
        stationary at N(0, 1); a fresh draw at each episode start); None (an
        independent draw in :meth:`ScaleLearner.explore`) when ρ = 0."""
        rho = self.scfg.noise_correlation
        if rho <= 0:
            return None
        shape = (self.b, self.dims.n_uav, self.dims.act_dim)
        z = torch.randn(shape, generator=self.learner.gen, device=self.device)
        if self.eps is None:
            self.eps = z
        else:
            self.eps = self.eps.mul_(rho).add_(z, alpha=math.sqrt(1 - rho**2))
        return self.eps

    def _tally(self, reward: torch.Tensor, r: torch.Tensor, m: Any) -> None:
        """Add a slot's rewards and metrics to the episodes' sums."""
        ep = self.episode
        ep["return"] += reward[:, 0]
        ep["learn_return"] += r
        ep["cost"] += m.cost
        ep["similarity"] += m.similarity
        ep["sem_ok"] += (m.violations["semantic"] == 0).to(torch.float64)
        ep["collisions"] += m.violations["collision"].to(torch.float64)

    def learn(self, log: bool = False) -> None:
        """``updates_per_iter`` updates on batches of the buffer (after the warm-up);
        ``log``: keep the last one's losses for ``train.csv``."""
        lr, cfg = self.learner, self.cfg
        if self.it * self.b < self.scfg.warmup or len(self.buffer) < cfg.learning.batch_size:
            return
        for _ in range(self.scfg.updates_per_iter):
            losses = lr.update(self.buffer.sample(cfg.learning.batch_size, lr.gen))
        if log:
            self.last_loss = {k: float(v) for k, v in losses.items()}

    def end_episode(self) -> None:
        """The finished episodes' ``train.csv`` row (means over the B scenarios) and
        new exploration scales."""
        ep, n = self.episode, self.horizon
        row = {
            "iteration": self.it,
            "env_steps": self.it * self.b,
            "updates": self.learner.updates,
            "samples": self.samples(),
            "wall_s": round(self.wall_s(), 3),
            "return": float(ep["return"].mean()),
            "learn_return": float(ep["learn_return"].mean()),
            "cost": float(ep["cost"].mean()),
            "similarity": float(ep["similarity"].mean() / n),
            "sem_ok": float(ep["sem_ok"].mean() / n),
            "collisions": float(ep["collisions"].mean()),
            "noise": float(self.sigma.mean()),
            **{k: self.last_loss.get(k, float("nan")) for k in self.LOSS_KEYS},
        }
        self.train_rows.append(row)
        self.episode = self._zeros()
        self._draw_sigma()
        self.eps = None

    def evaluate(self) -> dict[str, Any]:
        """The deterministic actor on the evaluation seeds, paired against the
        reference: an ``eval.csv`` row, ``best.pt`` when it is the best so far,
        ``record.json`` and ``curve.png``."""
        s = self.scfg
        pol = LearnedPolicy(self.learner.actor, self.cfg, self.dims, self.device)
        rows = evaluate_policy(self.sc, pol, list(s.eval_seeds), s.eval_horizon)
        self.learner.actor.train()
        best_before = self.best()
        row = {
            "iteration": self.it,
            "env_steps": self.it * self.b,
            "updates": self.learner.updates,
            "samples": self.samples(),
            "wall_s": round(self.wall_s(), 3),
            **paired(rows, self.reference),
        }
        self.eval_rows.append(row)
        write_csv(self.out / "eval.csv", self.eval_rows)
        if not best_before or row["return"] > best_before["return"]:
            selected = {**row, "eval_seeds": list(s.eval_seeds), "reference": s.reference}
            save_policy(
                self.out / "best.pt",
                self.learner.actor,
                self.cfg,
                self.dims,
                self.record(selected=selected),
            )
        best = self.best()
        record = self.record(
            last=row,
            best=best,
            eval_seeds=list(s.eval_seeds),
            reference=s.reference,
            config=self.cfg.to_dict(),
        )
        atomic_write_text(self.out / "record.json", json.dumps(record, indent=1) + "\n")
        title = f"{self.cfg.name} ({self.cfg.preset}, scale), {self.sc.name}, seed {self.seed}"
        _plot(self.out / "curve.png", self.eval_rows, best, title, s.reference)
        return row

    # -- the loop ------------------------------------------------------------------

    def run(self, progress: bool = True, stop_after: int | None = None) -> ScaleResult:
        """Train to ``steps`` transitions (or ``stop_after``, after a checkpoint, as if
        stopped there); Ctrl-C checkpoints after the iteration in progress and
        raises KeyboardInterrupt."""
        from tqdm import tqdm

        s, b = self.scfg, self.b
        if not self.cur:
            self.start()
        self.t0 = time.perf_counter()
        self.resumed_at = (self.it, self.samples(), self.t0)
        eval_every = max(1, s.eval_every // b)
        ckpt_every = max(1, s.checkpoint_every // b)
        stop_it = self.total_iters
        if stop_after is not None:
            stop_it = min(stop_it, math.ceil(stop_after / b))
        bar = tqdm(
            total=self.total_iters * b,
            initial=self.it * b,
            disable=not progress,
            unit="tr",
            desc=f"{self.cfg.name} scale",
            smoothing=0.05,
        )
        stop = _Interrupt()
        with stop:
            while self.it < stop_it:
                self.iterate()
                bar.update(b)
                if self.it % eval_every == 0 or self.it == self.total_iters:
                    self.evaluate()
                if self.it % ckpt_every == 0 or self.it == stop_it or stop.asked:
                    self.checkpoint()
                if stop.asked:
                    bar.close()
                    raise KeyboardInterrupt
                if progress and (self.it % 5 == 0 or self.it == stop_it):
                    bar.set_postfix(self._postfix(), refresh=False)
        bar.close()
        last = self.eval_rows[-1] if self.eval_rows else {}
        return ScaleResult(
            self.out,
            self.out / "policy.pt",
            self.it * b,
            self.learner.updates,
            self.samples(),
            self.wall_s(),
            last,
            self.best(),
        )

    def _postfix(self) -> dict[str, str]:
        it0, s0, t0 = self.resumed_at
        dt = max(time.perf_counter() - t0, 1e-9)
        post = {
            "tr/s": f"{(self.it - it0) * self.b / dt:.0f}",
            "smp/s": f"{(self.samples() - s0) / dt:.0f}",
        }
        if self.eval_rows:
            e = self.eval_rows[-1]
            post["eval"] = f"{e['return']:.2f}"
            post[f"vs {self.scfg.reference}"] = f"{e['d_return']:+.2f}"
        return post


class _Interrupt:
    """Within the block, a first Ctrl-C (SIGINT) only sets :attr:`asked` (the loop
    checkpoints at the end of its iteration and stops); a second one interrupts at
    once. Outside the main thread nothing is changed."""

    def __init__(self) -> None:
        self.asked = False
        self._old: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        if self.asked:
            raise KeyboardInterrupt
        self.asked = True

    def __enter__(self) -> "_Interrupt":
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def train_scale(
    cfg: AlgoConfig,
    sc: Scenario,
    seed: int,
    scfg: ScaleConfig,
    out: str | Path,
    resume: bool = True,
    progress: bool = True,
    meta: dict[str, Any] | None = None,
    stop_after: int | None = None,
) -> ScaleResult:
    """Train ``cfg`` on ``sc`` with ``seed`` by the scale recipe; files in ``out``.

    Args:
        resume: continue from ``out/checkpoint.pt`` when it exists (its algorithm,
            scenario, seed and settings other than :data:`FREE_FIELDS` must match).
        progress: a tqdm bar with transitions/s, learner samples/s and the last
            evaluation against the reference.
        meta: extra entries of the saved records (e.g. the command).
        stop_after: stop (after a checkpoint) once this many transitions are done,
            as if stopped there; for tests of resumption.
    """
    trainer = ScaleTrainer(cfg, sc, seed, scfg, out, meta)
    trainer.start(resume)
    return trainer.run(progress, stop_after)
