"""The settings of a scale run (:mod:`rl.scale`), apart from it so that the
``uavopt`` command reads their defaults without importing torch."""

from dataclasses import dataclass

from uavopt.env.actions import OFFSET_FLIGHTS

from .config import AlgoConfig, ConfigError

__all__ = [
    "CURRICULA",
    "FREE_FIELDS",
    "OFF_POLICY_FIELDS",
    "PRECISIONS",
    "PPOConfig",
    "ScaleConfig",
    "heuristic_prior",
]

#: the curricula of :attr:`ScaleConfig.curriculum`
CURRICULA = ("none", "delta_th", "penalty")
#: ScaleConfig fields a resumed run may change (they do not change its numbers)
FREE_FIELDS = ("steps", "device", "threads", "checkpoint_every")
#: The learner's update arithmetic (:attr:`ScaleConfig.precision`).
PRECISIONS = ("float32", "bfloat16")
#: ScaleConfig fields of the off-policy collection, which an on-policy run
#: (:mod:`rl.ppo`) does not read: it samples its own Gaussian policy from the first
#: slot and updates once per rollout
OFF_POLICY_FIELDS = ("updates_per_iter", "warmup", "noise_min", "noise_max", "noise_correlation")


@dataclass(frozen=True)
class ScaleConfig:
    """How a scale run collects, learns and selects (the networks and the update
    rule are an :class:`rl.config.AlgoConfig`, whose ``batch_size`` is the batch).

    Attributes:
        steps: environment transitions in total (rounded up to whole iterations).
        num_envs: B, scenarios stepped together (one iteration = B transitions).
        updates_per_iter: gradient updates per iteration, set apart from B: an
            update per ``num_envs / updates_per_iter`` transitions, and
            ``batch_size · updates_per_iter / num_envs`` learner samples per
            transition.
        warmup: transitions of random actions (:func:`rl.nets.warmup_actions`)
            before the actor acts and the first update.
        noise_min, noise_max: the range of the exploration noise's standard
            deviation on the continuous action entries (flight, shares): each
            scenario draws its own, uniformly, at each episode start, so that one
            collection covers near-greedy and wide exploration (TD3 and DDPG; SAC
            samples its own policy). Equal values: one noise for all.
        noise_correlation: ρ in [0, 1), the exploration noise's correlation from one
            slot to the next in each scenario (AR(1): ``ρ eps + sqrt(1 - ρ²) z``,
            about ``1 / (1 - ρ)`` slots of memory, redrawn at each episode start), so
            that a flight's deviation is held long enough for its effect on later
            slots to show (TD3 and DDPG; 0: independent draws, the default).
        reward_scale: the learner's reward is this times the (curriculum's) slot
            reward; evaluations and reported returns are the scenario's own.
        curriculum: ``"none"``, ``"delta_th"`` (the learner's semantic penalty is
            charged against a threshold rising linearly from
            ``curriculum_start`` to the scenario's δ_th over ``curriculum_steps``
            transitions) or ``"penalty"`` (the penalty weight rises linearly from
            ``curriculum_start`` to 1, the scenario's own penalties).
        curriculum_start: the curriculum's first δ_th in (0, δ_th] or first
            penalty weight in [0, 1].
        curriculum_steps: transitions over which the curriculum reaches the
            scenario's own values.
        eval_every: transitions between evaluations (and one at the end).
        eval_seeds: evaluation episode seeds (fixed; not the test seeds).
        reference: the fixed policy every evaluation is paired against on the same
            seeds (a heuristic of :data:`uavopt.policies.POLICIES`).
        eval_horizon: slots per evaluation episode (default the scenario's T).
        horizon: slots per training episode (default T).
        checkpoint_every: transitions between checkpoints (and one at the end);
            at most the replay capacity.
        device: torch device of the environments, the replay buffer and the
            learner (``"cpu"``, ``"cuda"``).
        threads: torch CPU threads (0 leaves torch's default).
        precision: the learner's update arithmetic: ``"float32"`` (the default) or
            ``"bfloat16"`` (mixed precision, as FastTD3's AMP: the networks' hidden
            layers compute in bfloat16 under :func:`torch.autocast`, with float32
            weights, optimiser state, gradients' accumulation, and float32 output
            layers, so that the critic's value and the actor's action keep float32
            resolution; the model's physics stays float64). bfloat16 matmuls run on
            CPUs with AVX512-BF16 or AMX and on GPUs several times faster than
            float32 (``benchmarks/rl_throughput.py --bf16``); acting stays float32.
            Part of a run's identity: it changes the numbers.
    """

    steps: int = 1_000_000
    num_envs: int = 512
    updates_per_iter: int = 5
    warmup: int = 5120
    noise_min: float = 0.05
    noise_max: float = 0.3
    noise_correlation: float = 0.0
    reward_scale: float = 1.0
    curriculum: str = "none"
    curriculum_start: float = 0.5
    curriculum_steps: int = 200_000
    eval_every: int = 50_000
    eval_seeds: tuple[int, ...] = tuple(range(1000, 1010))
    reference: str = "kmeans-high"
    eval_horizon: int | None = None
    horizon: int | None = None
    checkpoint_every: int = 100_000
    device: str = "cpu"
    threads: int = 1
    precision: str = "float32"

    def __post_init__(self) -> None:
        from uavopt.policies import POLICIES

        if self.precision not in PRECISIONS:
            raise ConfigError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        positive = ("steps", "num_envs", "updates_per_iter", "eval_every", "checkpoint_every")
        for key in (*positive, "curriculum_steps"):
            if getattr(self, key) < 1:
                raise ConfigError(f"{key} must be >= 1, got {getattr(self, key)!r}")
        for key in ("warmup", "threads"):
            if getattr(self, key) < 0:
                raise ConfigError(f"{key} must be >= 0, got {getattr(self, key)!r}")
        if self.noise_min < 0:
            raise ConfigError(f"noise_min must be >= 0, got {self.noise_min!r}")
        if not 0 <= self.noise_correlation < 1:
            raise ConfigError(
                f"noise_correlation must lie in [0, 1), got {self.noise_correlation!r}"
            )
        if self.noise_max < self.noise_min:
            raise ConfigError(
                f"noise_max must be >= noise_min ({self.noise_min!r}), got {self.noise_max!r}"
            )
        if not self.reward_scale > 0:
            raise ConfigError(f"reward_scale must be > 0, got {self.reward_scale!r}")
        if self.curriculum not in CURRICULA:
            raise ConfigError(f"curriculum must be one of {CURRICULA}, got {self.curriculum!r}")
        if self.curriculum == "penalty" and not 0 <= self.curriculum_start <= 1:
            raise ConfigError(
                f"curriculum_start (the first penalty weight) must lie in [0, 1], got "
                f"{self.curriculum_start!r}"
            )
        if self.curriculum == "delta_th" and not self.curriculum_start > 0:
            raise ConfigError(
                f"curriculum_start (the first δ_th) must be > 0, got {self.curriculum_start!r}"
            )
        if self.reference not in POLICIES:
            raise ConfigError(
                f"reference must be a heuristic, one of {sorted(POLICIES)}, got {self.reference!r}"
            )
        if not self.eval_seeds:
            raise ConfigError("eval_seeds must hold at least one seed")
        object.__setattr__(self, "eval_seeds", tuple(int(s) for s in self.eval_seeds))
        for key in ("eval_horizon", "horizon"):
            if getattr(self, key) is not None and getattr(self, key) < 1:
                raise ConfigError(f"{key} must be >= 1, got {getattr(self, key)!r}")


@dataclass(frozen=True)
class PPOConfig:
    """The on-policy learner's settings (:mod:`rl.ppo`, ``--algo mappo``, ``ippo``,
    ``han-mappo``, ``han-ippo``); collection, levers and selection are a
    :class:`ScaleConfig`'s, the networks and learning rates an
    :class:`rl.config.AlgoConfig`'s (``batch_size`` is the minibatch).

    Attributes:
        rollout_len: slots per rollout of the B scenarios (B · rollout_len
            transitions per update phase); a rollout that ends inside an episode
            bootstraps from the value of its last state.
        epochs: passes over a rollout (learner samples per transition).
        clip: ε of the clipped surrogate, the ratio held to [1 - ε, 1 + ε].
        vf_clip: the value's clipping around its collection-time prediction
            (PPO2's clipped value loss); 0 turns it off.
        gae_lambda: λ of GAE(λ) (γ is the AlgoConfig's ``gamma``).
        ent_coef: weight of the entropy bonus (the Gaussian's, per agent).
        max_grad_norm: each network's gradient is clipped to this global norm.
        anneal_lr: learning rates fall linearly from the AlgoConfig's to 0 over
            the run's update phases (then ``steps`` is part of the run: a resumed
            run keeps it).
        norm_adv: advantages normalised to zero mean, unit variance per minibatch.
        log_std_init: the policy's log standard deviation at the start (a learned
            parameter per agent and action entry, independent of the state).
    """

    rollout_len: int = 16
    epochs: int = 5
    clip: float = 0.2
    vf_clip: float = 0.0
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    anneal_lr: bool = True
    norm_adv: bool = True
    log_std_init: float = -1.5

    def __post_init__(self) -> None:
        for key in ("rollout_len", "epochs"):
            if getattr(self, key) < 1:
                raise ConfigError(f"{key} must be >= 1, got {getattr(self, key)!r}")
        for key in ("clip", "max_grad_norm"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"{key} must be > 0, got {getattr(self, key)!r}")
        for key in ("vf_clip", "ent_coef"):
            if not getattr(self, key) >= 0:
                raise ConfigError(f"{key} must be >= 0, got {getattr(self, key)!r}")
        if not 0 <= self.gae_lambda <= 1:
            raise ConfigError(f"gae_lambda must lie in [0, 1], got {self.gae_lambda!r}")
        if not -5.0 <= self.log_std_init <= 1.0:
            raise ConfigError(f"log_std_init must lie in [-5, 1], got {self.log_std_init!r}")


def heuristic_prior(cfg: AlgoConfig) -> bool:
    """Whether a config's policy leans on a heuristic's decision: demonstrations
    (``demo``), an offset flight encoding (its zero action is a centroid
    heuristic's flight), the link bias (its zero action is k-means' offloading),
    a prior's pull towards either, or model-based shares, offloading or migration
    (``allocation``). The waypoint flight, its agent spread, the paper's
    offloading decoding and the keep bias of migration are none."""
    return bool(
        cfg.demos.demo is not None
        or cfg.encoding.flight in OFFSET_FLIGHTS
        or cfg.priors.link_prior
        or cfg.priors.flight_prior
        or cfg.priors.offload_prior
        or cfg.encoding.allocation is not None
    )
