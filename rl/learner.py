"""One learner for every registered algorithm: TD3, DDPG and SAC updates.

Each rule's update is one function that reads top to bottom (:func:`td3_update`,
:func:`ddpg_update`, :func:`sac_update`, dispatched by ``AlgoConfig.update``); the
parts they share are :class:`Learner`'s methods:

- critic target ``y = r + γ (1 - terminated) Q'(s', a')`` with ``a'`` from the target
  actor (TD3: plus clipped smoothing noise; DDPG: the relaxed sample), or for SAC from
  the online actor with ``- α log π(a'|s')``; twin critics take the minimum
  (clipped double-Q);
- the critic regresses both heads on ``y``;
- every ``policy_delay`` critic updates, the actors ascend ``Q(s, a(o))`` through the
  relaxed (gumbel-softmax) actions of every agent at once (SAC: ``min Q - α log π``,
  and the temperature α follows its target entropy ``-act_dim`` per agent), then the
  targets move by Polyak averaging with rate τ.

No ``.item()`` in the update: losses come back as detached tensors.
"""

import copy
from typing import Any

import torch

from .config import AlgoConfig
from .nets import (
    GRAPH_FIELDS,
    Actor,
    Critic,
    Dims,
    bc_loss,
    flight_prior_loss,
    offload_prior_loss,
    share_prior_loss,
    squash,
)

__all__ = ["UPDATES", "Learner", "ddpg_update", "sac_update", "td3_update"]


def _adam(params: Any, lr: float) -> torch.optim.Optimizer:
    """Adam with the fused (one kernel for every parameter) implementation where
    torch has it, else the multi-tensor one: the same update up to round-off."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


class Learner:
    """Networks, targets, optimisers and the noise generator of one algorithm.

    Args:
        cfg: the algorithm.
        dims: scenario sizes (:class:`rl.nets.Dims`).
        device: torch device of every tensor (``"cpu"``, ``"cuda"``).
        seed: seeds the parameter initialisation (inside a forked global RNG, which
            is left as it was) and the learner's own ``torch.Generator``.
    """

    def __init__(self, cfg: AlgoConfig, dims: Dims, device: Any = "cpu", seed: int = 0) -> None:
        self.cfg, self.dims = cfg, dims
        self.device = torch.device(device)
        self.gen = torch.Generator(device=self.device)
        self.gen.manual_seed(int(seed))
        # parameters are drawn on the CPU from the seed; the global generator is
        # restored afterwards and no CUDA generator is touched
        with torch.random.fork_rng(devices=[]):
            torch.default_generator.manual_seed(int(seed))
            actor, critic = Actor(cfg, dims), Critic(cfg, dims)
        self.actor = actor.to(self.device)
        self.critic = critic.to(self.device)
        self.actor_t = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_t = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = _adam(self.actor.parameters(), cfg.learning.actor_lr)
        self.critic_opt = _adam(self.critic.parameters(), cfg.learning.critic_lr)
        self.log_alpha = torch.tensor(
            float(torch.log(torch.tensor(cfg.learning.init_alpha))), device=self.device
        )
        self.log_alpha.requires_grad_(cfg.update == "sac" and cfg.learning.learn_alpha)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.learning.critic_lr)
        self.target_entropy = -float(dims.act_dim)
        self.updates = 0
        self.cloned = 0  # behaviour-cloning warm-start updates done
        self._actor_params = list(self.actor.parameters())
        # (target, source) parameter lists of the Polyak averaging, listed once
        pairs = [(self.critic_t, self.critic)]
        if cfg.update != "sac":
            pairs.append((self.actor_t, self.actor))
        self._polyak = [(list(t.parameters()), list(s.parameters())) for t, s in pairs]

    # -- inputs -------------------------------------------------------------
    @property
    def critic_fields(self) -> tuple[str, ...]:
        """What the critic reads from a transition (besides the action)."""
        if self.cfg.networks.encoder != "han":
            return ("state",)
        return (*GRAPH_FIELDS, "state") if self.cfg.networks.han_skip else GRAPH_FIELDS

    def _critic_inputs(self, b: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
        return {k: b[prefix + k] for k in self.critic_fields}

    # -- acting -------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: torch.Tensor, mode: str = "explore") -> torch.Tensor:
        """Actions ``(..., N, act_dim)`` in [-1, 1] of observations ``(..., N, obs_dim)``
        (``mode`` as in :func:`rl.nets.squash`)."""
        a, _ = squash(self.cfg, self.dims, self.actor(obs), mode, self.gen)
        return a

    # -- the update ---------------------------------------------------------
    def update(self, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One gradient update on a batch of transitions (fields of the buffer): the
        rule's own function, :data:`UPDATES` (:func:`td3_update`,
        :func:`ddpg_update`, :func:`sac_update`).

        The batch is one-dimensional (``(B, ...)`` fields). The critic's inputs are
        laid out once (:meth:`rl.nets.Critic.prepare`) for its step and the actor's;
        in the actor step the critic's encoder runs without gradient (the graph does
        not depend on the actor), only the heads the loss reads are evaluated (TD3
        and DDPG: Q1), and gradients are computed for the actor's parameters alone.
        """
        return UPDATES[self.cfg.update](self, b)

    def td_target(self, b: dict[str, torch.Tensor], q2: torch.Tensor) -> torch.Tensor:
        """``(B,)`` ``r + γ (1 - terminated) q2``, or with n-step transitions ``r +
        discount q2`` (they carry γ^k of their bootstrap)."""
        if "discount" in b:
            return b["reward"] + b["discount"] * q2
        return b["reward"] + self.cfg.learning.gamma * (1.0 - b["terminated"]) * q2

    def critic_step(self, b: dict[str, torch.Tensor], ci: Any, y: torch.Tensor) -> dict:
        """Regress every critic head on the target ``y (B,)``; one optimiser step."""
        q = self.critic.value(self.critic.embed(ci), b["action"])
        critic_loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        return {"critic_loss": critic_loss.detach(), "q": q.detach().mean()}

    def actor_step(
        self, b: dict[str, torch.Tensor], pre: torch.Tensor, objective: torch.Tensor, out: dict
    ) -> None:
        """Ascend ``objective (B,)`` (the critic's value of the actor's actions, from
        pre-activations ``pre``), with TD3+BC's cloning term and the priors' pulls
        where the config sets them; one optimiser step on the actor alone."""
        cfg, dims = self.cfg, self.dims
        w_bc = self.bc_weight()
        if w_bc > 0:
            # TD3+BC: the Q term normalised by its own scale, plus cloning of the
            # demonstrations in the batch
            bc = bc_loss(cfg, dims, pre, b["expert"], b["demo"])
            actor_loss = -(objective / objective.detach().abs().mean().clamp_min(1e-6)).mean()
            actor_loss = actor_loss + w_bc * bc
            out["bc_loss"] = bc.detach()
        else:
            actor_loss = -objective.mean()
        if cfg.priors.flight_prior:
            actor_loss = actor_loss + cfg.priors.flight_prior * flight_prior_loss(cfg, pre).mean()
        if cfg.priors.offload_prior:
            actor_loss = (
                actor_loss + cfg.priors.offload_prior * offload_prior_loss(dims, pre).mean()
            )
        if cfg.priors.share_prior:
            actor_loss = actor_loss + cfg.priors.share_prior * share_prior_loss(dims, pre).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward(inputs=self._actor_params)
        self.actor_opt.step()
        out["actor_loss"] = actor_loss.detach()

    def polyak(self) -> None:
        """Move the targets towards their networks (rate τ)."""
        with torch.no_grad():
            for tgt, src in self._polyak:
                torch._foreach_lerp_(tgt, src, self.cfg.learning.tau)

    def clone_step(self, b: dict[str, torch.Tensor]) -> torch.Tensor:
        """One actor update on the behaviour-cloning loss alone (the warm start of
        ``bc_pretrain``) over the flagged demonstrations of batch ``b``."""
        loss = bc_loss(self.cfg, self.dims, self.actor(b["obs"]), b["expert"], b["demo"])
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward(inputs=self._actor_params)
        self.actor_opt.step()
        self.cloned += 1
        return loss.detach()

    def bc_weight(self) -> float:
        """The behaviour-cloning weight of the next actor update: ``bc_weight``
        falling linearly to 0 over ``bc_decay`` actor updates (constant if 0)."""
        cfg = self.cfg
        if cfg.demos.bc_weight <= 0:
            return 0.0
        if cfg.demos.bc_decay <= 0:
            return cfg.demos.bc_weight
        done = self.updates // cfg.learning.policy_delay
        return cfg.demos.bc_weight * max(0.0, 1.0 - done / cfg.demos.bc_decay)

    # -- checkpoints --------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_t": self.actor_t.state_dict(),
            "critic_t": self.critic_t.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "updates": self.updates,
            "cloned": self.cloned,
            "gen": self.gen.get_state(),
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        for k in ("actor", "critic", "actor_t", "critic_t"):
            getattr(self, k).load_state_dict(s[k])
        for k in ("actor_opt", "critic_opt", "alpha_opt"):
            getattr(self, k).load_state_dict(s[k])
        with torch.no_grad():
            self.log_alpha.copy_(s["log_alpha"])
        self.updates = int(s["updates"])
        self.cloned = int(s.get("cloned", 0))
        self.gen.set_state(s["gen"].cpu())  # a generator's state is a CPU tensor


def _deterministic_update(lr: Learner, b: dict[str, torch.Tensor], target_mode: str) -> dict:
    """TD3 and DDPG: the target actor's ``a'`` (``target_mode`` of
    :func:`rl.nets.squash`), clipped double-Q where the critic is twin, the actor
    on Q1 every ``policy_delay`` updates, then the targets."""
    cfg, dims, gen = lr.cfg, lr.dims, lr.gen
    critic, critic_t = lr.critic, lr.critic_t
    ci = critic.prepare(lr._critic_inputs(b, ""))
    nci = critic_t.prepare(lr._critic_inputs(b, "next_"))
    with torch.no_grad():
        a2, _ = squash(cfg, dims, lr.actor_t(b["next_obs"]), target_mode, gen)
        q2 = critic_t.value(critic_t.embed(nci), a2)
        y = lr.td_target(b, q2.amin(-1) if cfg.twin else q2[..., 0])
    out = lr.critic_step(b, ci, y)
    if lr.updates % cfg.learning.policy_delay:
        return out
    pre = lr.actor(b["obs"])
    a, _ = squash(cfg, dims, pre, "train", gen)
    with torch.no_grad():
        x = critic.embed(ci)
    lr.actor_step(b, pre, critic.value(x, a, members=1)[..., 0], out)
    lr.polyak()
    return out


def td3_update(lr: Learner, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """TD3 (Fujimoto et al. 2018): target policy smoothing (clipped noise on ``a'``),
    clipped double-Q, delayed actor and target updates."""
    return _deterministic_update(lr, b, "target")


def ddpg_update(lr: Learner, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """DDPG (MADDPG's update): ``a'`` the target actor's relaxed sample, one critic."""
    return _deterministic_update(lr, b, "train")


def sac_update(lr: Learner, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """SAC (Haarnoja et al. 2018): ``a'`` from the online actor with ``- α log
    π(a'|s')``, twin critics' minimum, the actor on ``min Q - α log π``, the
    temperature α towards the target entropy ``-act_dim`` per agent."""
    cfg, dims, gen = lr.cfg, lr.dims, lr.gen
    critic, critic_t = lr.critic, lr.critic_t
    ci = critic.prepare(lr._critic_inputs(b, ""))
    nci = critic_t.prepare(lr._critic_inputs(b, "next_"))
    alpha = lr.log_alpha.detach().exp()
    with torch.no_grad():
        a2, logp2 = squash(cfg, dims, lr.actor(b["next_obs"]), "train", gen)
        q2 = critic_t.value(critic_t.embed(nci), a2).amin(-1) - alpha * logp2.sum(-1)
        y = lr.td_target(b, q2)
    out = lr.critic_step(b, ci, y)
    if lr.updates % cfg.learning.policy_delay:
        return out
    pre = lr.actor(b["obs"])
    a, logp = squash(cfg, dims, pre, "train", gen)
    with torch.no_grad():
        x = critic.embed(ci)
    lr.actor_step(b, pre, critic.value(x, a).amin(-1) - alpha * logp.sum(-1), out)
    if cfg.learning.learn_alpha:
        alpha_loss = -(lr.log_alpha * (logp.detach() + lr.target_entropy)).mean()
        lr.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        lr.alpha_opt.step()
        out["alpha"] = alpha.detach()
    lr.polyak()
    return out


#: The update of each rule (``AlgoConfig.update``).
UPDATES = {"td3": td3_update, "ddpg": ddpg_update, "sac": sac_update}
