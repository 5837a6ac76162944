"""Algorithm configurations and their registry.

Every algorithm is a configuration of the same parts (:mod:`rl.nets`,
:mod:`rl.learner`): an encoder (``"han"`` or ``"mlp"``), an update rule (``"td3"``,
``"ddpg"``, ``"sac"``) and whether ``solvers.allocate`` sets the shares. The tests
iterate over :data:`ALGORITHMS`.
"""

import dataclasses
from dataclasses import dataclass
from typing import Any

from .han import VARIANTS

__all__ = ["ALGORITHMS", "AlgoConfig", "ConfigError", "get_config"]


class ConfigError(ValueError):
    """An unknown algorithm, an unknown key or an out-of-range value."""


@dataclass(frozen=True)
class AlgoConfig:
    """One algorithm, every hyper-parameter a field (defaults are the paper's).

    Attributes:
        name: registry name.
        update: ``"td3"`` (twin critics, target smoothing, clipped double-Q, delayed
            actor), ``"ddpg"`` (one critic, no smoothing) or ``"sac"`` (twin critics,
            squashed-Gaussian actor, learned temperature).
        encoder: ``"han"`` (actors on their ego graph, critics on the slot graph) or
            ``"mlp"`` (actors on the flat observation, critics on the global state).
        han_variant: ``"full"``, ``"no-het"`` or ``"no-fusion"`` (:mod:`rl.han`).
        allocation: ``None`` (the actor emits the share logits too) or ``"kkt"``
            (the hybrid: the actor decides flight, offloading and migration and
            ``solvers.allocate(method="kkt")`` sets bandwidth and CPU exactly).
        actor_lr, critic_lr: Adam learning rates.
        gamma: discount factor γ per slot.
        tau: soft target update rate τ.
        batch_size: transitions per gradient update.
        buffer_size: replay capacity [transitions].
        policy_delay: critic updates per actor (and target) update.
        target_noise, noise_clip: TD3 target smoothing: N(0, target_noise) clipped to
            ±noise_clip on the continuous action entries.
        explore_noise: std of the Gaussian exploration noise on continuous entries.
        gumbel_tau: gumbel-softmax temperature of offloading and migration.
        init_alpha: SAC's initial temperature α; learn_alpha: learn it (target
            entropy -action_dim per agent).
        hidden: width of every hidden layer; layers: hidden layers per MLP head.
        han_dim, han_heads: HAN embedding width and attention heads.
        share_params: one actor head shared by all agents (with a one-hot agent id
            appended to its input) instead of one head per agent.
    """

    name: str
    update: str = "td3"
    encoder: str = "han"
    han_variant: str = "full"
    allocation: str | None = None
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    buffer_size: int = 1_000_000
    policy_delay: int = 2
    target_noise: float = 0.2
    noise_clip: float = 0.5
    explore_noise: float = 0.1
    gumbel_tau: float = 1.0
    init_alpha: float = 0.05
    learn_alpha: bool = True
    hidden: int = 128
    layers: int = 2
    han_dim: int = 64
    han_heads: int = 4
    share_params: bool = False

    def __post_init__(self) -> None:
        choices = {
            "update": ("td3", "ddpg", "sac"),
            "encoder": ("han", "mlp"),
            "han_variant": VARIANTS,
            "allocation": (None, "kkt"),
        }
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise ConfigError(f"{key} must be one of {allowed}, got {getattr(self, key)!r}")
        positive = ("actor_lr", "critic_lr", "batch_size", "buffer_size", "policy_delay")
        positive += ("gumbel_tau", "hidden", "han_dim", "han_heads", "init_alpha")
        for key in positive:
            if not getattr(self, key) > 0:
                raise ConfigError(f"{key} must be > 0, got {getattr(self, key)!r}")
        for key in ("gamma", "tau"):
            if not 0 < getattr(self, key) <= 1:
                raise ConfigError(f"{key} must lie in (0, 1], got {getattr(self, key)!r}")
        for key in ("target_noise", "noise_clip", "explore_noise"):
            if getattr(self, key) < 0:
                raise ConfigError(f"{key} must be >= 0, got {getattr(self, key)!r}")
        if self.layers < 1:
            raise ConfigError(f"layers must be >= 1, got {self.layers}")
        if self.han_dim % self.han_heads:
            raise ConfigError(f"han_dim={self.han_dim} must be a multiple of han_heads")

    @property
    def twin(self) -> bool:
        """Two critics (clipped double-Q)."""
        return self.update in ("td3", "sac")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "AlgoConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown config keys {unknown}; known: {sorted(known)}")
        return cls(**d)


ALGORITHMS: dict[str, AlgoConfig] = {
    c.name: c
    for c in (
        AlgoConfig("han-matd3"),
        AlgoConfig("matd3", encoder="mlp"),
        AlgoConfig("maddpg", update="ddpg", encoder="mlp", policy_delay=1),
        AlgoConfig("masac", update="sac", encoder="mlp", policy_delay=1),
        AlgoConfig("han-matd3-no-het", han_variant="no-het"),
        AlgoConfig("han-matd3-no-fusion", han_variant="no-fusion"),
        AlgoConfig("hybrid-han-matd3", allocation="kkt"),
    )
}


def get_config(name: str, **overrides: Any) -> AlgoConfig:
    """The registered config ``name`` with some fields replaced.

    Raises:
        ConfigError: an unknown name or key, or a bad value.
    """
    if name not in ALGORITHMS:
        raise ConfigError(f"unknown algorithm {name!r}; choose one of {sorted(ALGORITHMS)}")
    base = ALGORITHMS[name].to_dict()
    bad = sorted(set(overrides) - set(base))
    if bad:
        raise ConfigError(f"unknown config keys {bad}; known: {sorted(base)}")
    return AlgoConfig.from_dict({**base, **overrides})
