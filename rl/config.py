"""Algorithm configurations, their registry and the hyper-parameter presets.

Every algorithm is a configuration of the same parts (:mod:`rl.nets`,
:mod:`rl.learner`): an encoder (``"han"`` or ``"mlp"``), an update rule (``"td3"``,
``"ddpg"``, ``"sac"``) and whether ``solvers.allocate`` sets the shares. The tests
iterate over :data:`ALGORITHMS`.

A **preset** (:data:`PRESETS`) is one set of hyper-parameters applied to every
algorithm alike, recorded in the config (``AlgoConfig.preset``) and so with every
run and saved policy:

- ``"paper"``: the paper's hyper-parameters and its flight encoding (speed, heading,
  pitch), uniform random warm-up actions (the :class:`AlgoConfig` field defaults).
- ``"uavopt-v1"`` (the default): the project's preset, see :data:`PRESETS` for
  every value and the reason for it in ``docs/rl.md``.

A preset also sets training fields (:class:`TrainConfig`, re-exported by
:mod:`rl.train`: environments,
updates per iteration, warm-up); :func:`train_overrides` returns them.

An :class:`AlgoConfig` is its name, update rule and preset and seven parts
(:data:`PART_TYPES`), each a frozen dataclass with its documented fields and their
checks; the checks that read two parts are the config's own. Most of this module's
lines are those fields' documentation and the reasons of the presets' values.
"""

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

from uavopt.env.actions import FLIGHT_ENCODINGS, OFFSET_FLIGHTS

#: The HAN encoder's variants (:class:`rl.han.HANEncoder`): the full encoder and the
#: two ablations of the paper.
VARIANTS = ("full", "no-het", "no-fusion")
#: What the actor's flight entries read (:attr:`NetworkConfig.flight_inputs`).
FLIGHT_INPUTS = ("all", "positions")

__all__ = [
    "ALGORITHMS",
    "CONFIG_PARTS",
    "DEFAULT_PRESET",
    "FLAT_FIELDS",
    "ON_POLICY",
    "PART_OF",
    "PART_TYPES",
    "PRESETS",
    "AlgoConfig",
    "ConfigError",
    "DemoConfig",
    "EncodingConfig",
    "ExplorationConfig",
    "LearningConfig",
    "NetworkConfig",
    "ObjectiveConfig",
    "PriorConfig",
    "TrainConfig",
    "get_config",
    "train_overrides",
]

#: The on-policy update rules (:mod:`rl.ppo`; ``AlgoConfig.update``).
ON_POLICY_UPDATES = ("mappo", "ippo")
#: Demonstrators of the solver-taught variant (``DemoConfig.demo``).
DEMOS = (None, "kmeans")
#: How the slot hybrid completes a flight (:attr:`EncodingConfig.slot_completion`).
SLOT_COMPLETIONS = ("greedy", "exact")


class ConfigError(ValueError):
    """An unknown algorithm, an unknown key or an out-of-range value."""


def _check(
    part: Any,
    choices: dict[str, tuple] | None = None,
    positive: tuple[str, ...] = (),
    non_negative: tuple[str, ...] = (),
) -> None:
    """Raise ConfigError naming the first field of ``part`` outside its choices, not
    > 0 or < 0."""
    for key, allowed in (choices or {}).items():
        if getattr(part, key) not in allowed:
            raise ConfigError(f"{key} must be one of {allowed}, got {getattr(part, key)!r}")
    for key in positive:
        if not getattr(part, key) > 0:
            raise ConfigError(f"{key} must be > 0, got {getattr(part, key)!r}")
    for key in non_negative:
        if getattr(part, key) < 0:
            raise ConfigError(f"{key} must be >= 0, got {getattr(part, key)!r}")


@dataclass(frozen=True)
class NetworkConfig:
    """The networks: encoder, widths, heads and what they read.
    (:attr:`AlgoConfig.networks`)

    Attributes:
        encoder: ``"han"`` (actors on their ego graph, critics on the slot graph) or
            ``"mlp"`` (actors on the flat observation, critics on the global state).
        han_variant: ``"full"``, ``"no-het"`` or ``"no-fusion"`` (:mod:`rl.han`).
        hidden: width of every hidden layer; layers: hidden layers per MLP head.
        han_dim, han_heads: HAN embedding width and attention heads.
        share_params: one actor head shared by all agents (with a one-hot agent id
            appended to its input) instead of one head per agent.
        han_skip: HAN learners only: the actor head reads its flat observation beside
            the ego-graph embedding, the critic head the global state beside the UAV
            embeddings. The attention pools MTs into one vector per UAV, which loses
            which MT is which, while the head emits one offloading score (and share
            logits) per MT index; measured in docs/history.md.
        afterstate: the critic head also reads what the flight action does to the
            geometry (:func:`rl.nets.afterstate_features`: the UAV positions after
            the move and every UAV-MT distance and elevation there), computed from
            the global state and the action; waypoint, centroid and voronoi flight, and
            for HAN critics with ``han_skip`` (they need the global state).
        mt_head: the width of a per-MT actor head (0: off, the default, a flat head
            emits every entry): the flat head then emits the flight and a context
            of this width, and one MLP, shared by the MTs, maps the context beside
            MT m's observation block (mask, relative position, task, gain, P_LoS)
            to MT m's entries (offloading score, migration logits, shares). The
            same weights score every MT (M times the data per weight), so that a
            score can follow the MT's own gain and position; an architecture, not
            a heuristic's decision.
        flight_inputs: what the actor's flight entries read: ``"all"`` (the
            default: the head that emits every entry, on the whole observation) or
            ``"positions"`` (a head of their own, per agent, on the geometry alone:
            its position and battery, the other UAVs' offsets and every observed
            MT's mask and offset; no task sizes, gains, P_LoS or velocities). The
            waypoint is then a function of where things are, not of the slot's
            random tasks and fading; an architecture, not a heuristic's decision.
    """

    encoder: str = "han"
    han_variant: str = "full"
    hidden: int = 128
    layers: int = 2
    han_dim: int = 64
    han_heads: int = 4
    share_params: bool = False
    han_skip: bool = False
    afterstate: bool = False
    mt_head: int = 0
    flight_inputs: str = "all"

    def __post_init__(self) -> None:
        _check(
            self,
            choices={
                "encoder": ("han", "mlp"),
                "han_variant": VARIANTS,
                "flight_inputs": FLIGHT_INPUTS,
            },
            positive=("hidden", "han_dim", "han_heads"),
        )
        if self.layers < 1:
            raise ConfigError(f"layers must be >= 1, got {self.layers}")
        if self.mt_head < 0:
            raise ConfigError(f"mt_head must be >= 0 (0: off), got {self.mt_head!r}")
        if self.han_dim % self.han_heads:
            raise ConfigError(f"han_dim={self.han_dim} must be a multiple of han_heads")
        if self.afterstate and self.encoder == "han" and not self.han_skip:
            raise ConfigError("afterstate with the HAN encoder needs han_skip=True (the state)")


@dataclass(frozen=True)
class LearningConfig:
    """The update rule's settings: learning rates, discount, targets, batch, replay,
    and the actor loss's regularisers (:attr:`AlgoConfig.learning`)

    Attributes:
        actor_lr, critic_lr: Adam learning rates.
        gamma: discount factor γ per slot.
        tau: soft target update rate τ.
        batch_size: transitions per gradient update.
        buffer_size: replay capacity [transitions].
        policy_delay: critic updates per actor (and target) update.
        target_noise, noise_clip: TD3 target smoothing: N(0, target_noise) clipped to
            ±noise_clip on the continuous action entries.
        preact_penalty: weight of ``mean_batch Σ pre²`` in the TD3/DDPG actor loss of
            the scale trainer (:mod:`rl.scale`), ``pre`` the actor's pre-activations
            before tanh / the offloading sigmoid / the migration softmax: a pull away
            from saturation, where the actor's gradient vanishes (0: off, the default).
        flight_smoothness: weight λ of the temporal smoothness term of the scale
            trainer's actor loss (CAPS, Mysore et al. 2021): ``λ mean_batch Σ_n
            ||f_n(o) - f_n(o')||²`` over the flight entries ``f`` of the actor's
            deterministic action (SAC: its mean's), ``o'`` the next slot's
            observation of the same scenario; a pull against flights that reverse
            every slot, which the critic's weak resolution of the flight lets
            through (0: off, the default).
        init_alpha: SAC's initial temperature α; learn_alpha: learn it (target
            entropy -action_dim per agent).
        straight_through: in the actor's loss and the critic's target, migration is
            the hard one-hot of the relaxed sample with the relaxed gradient
            (straight-through gumbel-softmax), so the critic is evaluated on the
            kind of action the buffer holds (the environment executes one-hots)
            instead of soft vectors it never saw in training.
        n_step: the critic's target sums ``n_step`` rewards before it bootstraps,
            ``y = Σ_{k<n} γ^k r_{t+k} + γ^n Q'(s_{t+n}, π'(s_{t+n}))`` (shorter at the
            episode's end, where it bootstraps from the final observation), so a
            flight's effect on the next slots' rewards reaches its Q value directly
            instead of through n bootstraps of a biased critic (Sutton 1988; the
            uncorrected off-policy form of Rainbow and D4PG). 1 is the paper's
            one-step target.
    """

    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    buffer_size: int = 1_000_000
    policy_delay: int = 2
    target_noise: float = 0.2
    noise_clip: float = 0.5
    preact_penalty: float = 0.0
    flight_smoothness: float = 0.0
    init_alpha: float = 0.05
    learn_alpha: bool = True
    straight_through: bool = False
    n_step: int = 1

    def __post_init__(self) -> None:
        _check(
            self,
            positive=(
                "actor_lr",
                "critic_lr",
                "batch_size",
                "buffer_size",
                "policy_delay",
                "n_step",
                "init_alpha",
            ),
            non_negative=("target_noise", "noise_clip", "preact_penalty", "flight_smoothness"),
        )
        for key in ("gamma", "tau"):
            if not 0 < getattr(self, key) <= 1:
                raise ConfigError(f"{key} must lie in (0, 1], got {getattr(self, key)!r}")


@dataclass(frozen=True)
class ObjectiveConfig:
    """What the learner optimises beside the environment's reward: the model's known
    cost terms and the placement term (:attr:`AlgoConfig.objective`)

    Attributes:
        known_cost: take the slot's cost out of what the critic learns (the scale
            trainer's TD3, DDPG and SAC, :mod:`rl.scale`): the critic learns
            ``G(s, a) = Q(s, a) + C(s, a)``, the value less the reward's cost part
            (the slot's penalties and the slots after it), on the target
            ``r + C + γ (-C(s', a') + G'(s', a'))`` with ``C(s', a')`` the model's
            exact cost of the target action (SPEC §9, :func:`uavopt.evaluate_slot`);
            the actor ascends ``-C̃(s, π(o)) + G(s, π(o))``, ``C̃`` the slot cost of
            its relaxed decision (:func:`uavopt.env.relaxed_cost.relaxed_slot_cost`,
            the model's cost on a one-hot one), so the gradient of the slot's own
            latency, energy and similarity is exact rather than learned; the critic
            reads the migration and share entries detached there (they act on the
            slot's own cost alone). It is the scenario's model, not a heuristic's
            decision (no prior).
        known_penalty_width: with ``known_cost`` and > 0, the δ_th penalty joins the
            known part as its smooth form ``ϑ4 σ((δ_th - δ) / width)``
            (:func:`uavopt.env.relaxed_cost.smooth_semantic_penalty`; the critic learns
            the rest, the step's difference from it): the offloading gets the model's
            gradient of the slot's δ_th penalty near δ_th (0: off, the default).
        lookahead_cost: with ``known_cost``, a known term in the critic's value:
            ``G(s, a) = κ(s, a) + G_θ(s, a)`` with ``κ(s, a) = -γ C̃(s ⊕ a, a)``, the
            relaxed cost of the same allocation at the positions the action's flight
            leads to (the slot's MTs and tasks; flight energy left out), a function
            of (s, a) that the model computes; the network learns the rest. The
            flight then gets the model's gradient of the next slot's latency and
            similarity (distance, elevation, coverage) instead of only the critic's.
        shaping: weight κ of potential-based reward shaping (Ng, Harada, Russell
            1999): the learner trains on ``r + γ Φ(s') - Φ(s)`` with ``Φ(s) = κ ·
            δ̄(s)``, where δ̄(s) is the similarity that offloading every MT to its
            best covering UAV would reach at the slot's positions
            (:func:`rl.train.placement_potential`). It rewards flight towards
            better placements in the slot it is flown instead of one slot later
            through the critic, and leaves the optimal policy unchanged; every
            evaluation and reported return is the unshaped r. 0 turns it off.
            The scale trainer (:mod:`rl.scale`) runs it with ``known_cost`` only,
            as a term of the model's known part: ``F(s, a) = κ (γ Φ(s ⊕ a) - Φ(s))``
            with ``s ⊕ a`` the UAVs where the action's flight takes them and the MTs
            where they are (:meth:`rl.scale.KnownCost.shaping_term`), so the actor
            gets the exact gradient of the next slot's reachable similarity in its
            flight (altitude and distance) instead of the critic's estimate; with
            the MTs held for one slot it is potential-based up to their motion.
    """

    known_cost: bool = False
    lookahead_cost: bool = False
    known_penalty_width: float = 0.0
    shaping: float = 0.0

    def __post_init__(self) -> None:
        _check(self, non_negative=("shaping",))
        if self.known_penalty_width < 0:
            raise ConfigError(f"known_penalty_width must be >= 0, got {self.known_penalty_width!r}")
        if self.known_penalty_width and not self.known_cost:
            raise ConfigError("known_penalty_width needs known_cost=True")
        if self.lookahead_cost and not self.known_cost:
            raise ConfigError("lookahead_cost needs known_cost=True (its term is the model's)")


@dataclass(frozen=True)
class ExplorationConfig:
    """The behaviour policy's exploration and the relaxed discrete samples.
    (:attr:`AlgoConfig.exploration`)

    Attributes:
        explore_noise: std of the Gaussian exploration noise on continuous entries.
        discrete_noise: scale of the behaviour policy's noise on the discrete entries
            (TD3/DDPG ``"explore"`` mode): the logistic noise on each offloading score
            and the gumbel noise on the migration logits are multiplied by it (1: the
            full draw, the default; 0: the deterministic choice, exploration on the
            continuous entries only). The relaxed ``"train"``/``"target"`` paths keep
            the full noise.
        gumbel_tau: gumbel-softmax temperature of offloading and migration.
        warmup_shares: the share logits of the warm-up's random actions:
            ``"uniform"`` (like every other entry) or ``"equal"`` (0, i.e. equal
            shares), so that early data does not say "offloading is bad" because
            random shares starve tasks.
    """

    explore_noise: float = 0.1
    discrete_noise: float = 1.0
    gumbel_tau: float = 1.0
    warmup_shares: str = "uniform"

    def __post_init__(self) -> None:
        _check(
            self,
            choices={"warmup_shares": ("uniform", "equal")},
            positive=("gumbel_tau",),
            non_negative=("explore_noise", "discrete_noise"),
        )


@dataclass(frozen=True)
class EncodingConfig:
    """The action encoding (how the actor's outputs decode to a decision) and the
    observation (:attr:`AlgoConfig.encoding`)

    Attributes:
        allocation: ``None`` (the actor emits the share logits too), ``"kkt"`` (the
            hybrid: the actor decides flight, offloading and migration and
            ``solvers.allocate(method="kkt")`` sets bandwidth and CPU exactly) or
            ``"equal"`` (the same, with equal shares: a diagnostic of how much of a
            learner's trouble are its shares) or ``"slot"`` (the slot hybrid: the
            actor decides the flight only; offloading, migration and shares come
            from ``solvers.solve_slot(method="greedy")`` at that flight, as in MPC's
            slot completion, :func:`rl.policy.solve_slots`; the actor still emits
            offloading and migration entries, which the environment ignores).
        slot_completion: how ``allocation = "slot"`` completes a flight:
            ``"greedy"`` (default: the rounded root relaxation and the exact
            shares, one relaxation a slot) or ``"exact"`` (``solve_slot``'s branch
            and bound to a relative gap of 1e-4: MPC's exact completion; about 25
            ms a slot at M = 10). ``uavopt evaluate --slot-completion`` sets it
            for an evaluation.
        flight: the environment's flight encoding, ``"velocity"`` (the paper's speed,
            heading, pitch), ``"waypoint"`` (a target point flown to, kept in the box),
            ``"centroid"`` (a target relative to the covered MTs' centroid),
            ``"voronoi"`` (relative to the centroid of the MTs nearest to the UAV:
            a = 0 at the lowest altitude is the k-means hover heuristic's flight),
            ``"kmeans"`` or ``"displacement"`` (relative to the UAV itself, one
            slot's reach: a = 0 hovers);
            :mod:`uavopt.env.actions`. The saved policy decodes with it.
        keep_bias: added to the "keep" logit of every migration choice (actor output
            and warm-up draws, every mode), so that an untrained actor migrates a
            task with probability (N-1) / (N-1 + e^keep_bias) instead of (N-1)/N.
        share_scale: the environment's share-logit scale
            (:attr:`uavopt.env.ActionLayout.share_scale`): share ratios span up to
            e^(2 share_scale), so a large scale lets one noisy logit starve a task
            (latency ∝ 1 / share).
        local_score: the score an MT's local option has in the action decoding
            (:attr:`uavopt.env.ActionLayout.local_score`): an MT is computed locally
            when no covering UAV's score (in (-1, 1)) beats it. 0 (the sign of a
            score decides) in ``paper``; lower makes serving the default and local
            computing a choice the actor has to make.
        flight_reach: the offset encodings' horizontal range as a fraction of R_U2M
            (:attr:`uavopt.env.ActionLayout.flight_reach`), in (0, 1]: the target is
            the encoding's centroid + (a0, a1) · flight_reach · R_U2M. Below 1 the
            flight becomes a local correction of the centroid: the same raw step of
            the actor or the same exploration noise moves the UAV less, and
            ``flight_prior`` holds it closer in metres. Needs ``"centroid"``,
            ``"voronoi"`` or ``"kmeans"`` flight when not 1.
        flight_spread: with ``flight="waypoint"``, the radius (a fraction of L/2,
            in [0, 1)) of the circle on which each agent's zero-output waypoint
            lies, agent ``i`` at the angle 2π i / N, at mid altitude: the actor adds
            the inverse tanh of that point to its flight pre-activations
            (:class:`rl.nets.Actor`), so that an untrained actor spreads the UAVs
            over the area by their identity instead of sending every one to the
            centre, where they collide. It depends on the agent's index alone (no
            state, no heuristic). 0 turns it off.
        offload_scale: the scores' scale in the relaxed offloading softmax
            (:class:`uavopt.env.actions.ActionLayout`), which the training's relaxed
            path (``known_cost``'s relaxed cost, the critic's decision features)
            reads; the executed offloading is the scores' argmax whatever the scale.
            Larger: the relaxed decision nearer the executed one. Default 4.
        observe_all: the actors' observations carry every MT's block, also those
            beyond R_U2M (the mask still says which the UAV covers), so that a UAV far
            from the MTs sees where they are (``uavopt.env.observe.observe``'s
            ``all_mts``); a feature of the state, not a heuristic's decision.
            False (the default): the paper's local observation.
        attend_all: with the HAN encoder and ``observe_all``, the actor's attention
            over its MT neighbours takes every observed MT, not only those it covers
            (:func:`rl.han.local_neighbourhood`), so that the encoder sees the MTs
            no UAV covers yet (the MLP head reads every block either way). False
            (the default): the attention's MTs are the covered ones, as in the paper.
    """

    allocation: str | None = None
    slot_completion: str = "greedy"
    flight: str = "velocity"
    keep_bias: float = 0.0
    share_scale: float = 4.0
    local_score: float = 0.0
    flight_reach: float = 1.0
    flight_spread: float = 0.0
    observe_all: bool = False
    offload_scale: float = 4.0
    attend_all: bool = False

    def __post_init__(self) -> None:
        choices = {
            "allocation": (None, "kkt", "equal", "slot"),
            "slot_completion": SLOT_COMPLETIONS,
            "flight": FLIGHT_ENCODINGS,
        }
        _check(
            self,
            choices=choices,
            positive=("share_scale", "offload_scale"),
            non_negative=("keep_bias",),
        )
        if not -1.0 <= self.local_score < 1.0:
            raise ConfigError(f"local_score must lie in [-1, 1), got {self.local_score!r}")
        if not 0.0 < self.flight_reach <= 1.0:
            raise ConfigError(f"flight_reach must lie in (0, 1], got {self.flight_reach!r}")
        if self.flight_reach != 1.0 and self.flight not in OFFSET_FLIGHTS:
            raise ConfigError(
                f"flight_reach needs flight='centroid', 'voronoi' or 'kmeans' (it scales "
                f"their offset), not {self.flight!r}"
            )
        if not 0.0 <= self.flight_spread < 1.0:
            raise ConfigError(f"flight_spread must lie in [0, 1), got {self.flight_spread!r}")
        if self.flight_spread and self.flight != "waypoint":
            raise ConfigError(
                f"flight_spread needs flight='waypoint' (it places the zero-output "
                f"waypoints), not {self.flight!r}"
            )


@dataclass(frozen=True)
class PriorConfig:
    """Heuristic priors: pulls towards a heuristic's decision in the actor's loss or
    the decoding (a policy with any of them on is not from scratch,
    :func:`rl.scale_config.heuristic_prior`) (:attr:`AlgoConfig.priors`)

    Attributes:
        flight_prior: weight λ of ``λ · Σ (a_flight - a0)²`` in the actor's loss
            (the deterministic action, summed over the 3 flight entries, averaged
            over agents; :func:`rl.nets.flight_prior_loss`), a0 = (0, 0, -1): no
            offset, the lowest altitude. With ``flight="voronoi"`` a0 is the
            k-means hover flight, so the actor leaves it only where the critic's
            gradient outweighs the pull (residual learning around a prior). Needs
            the ``"voronoi"`` encoding; 0 turns it off.
        prior_altitude: the altitude entry of a0 in [-1, 1] (-1: z_min, 1: z_max,
            the encodings' linear altitude map), or ``None``: ``flight_prior`` pulls
            the two horizontal entries only and leaves the altitude to the critic.
            -1 up to ``uavopt-v5``: there the pull holds tanh(u) at its saturated
            end, where the critic's gradient through tanh vanishes, so those
            learners fly at z_min, which is not the best altitude on calibrated-v1
            (docs/history.md).
        link_prior: β of the offloading scores' link bias in the action decoding
            (:attr:`uavopt.env.ActionLayout.link_prior`, :func:`uavopt.env.
            actions.link_bias`): a UAV's score is its action plus β times its
            uplink's SINR shortfall below the MT's best covering link (in units of
            10 dB, clipped at 1). A zero action then offloads every MT to its
            best-SINR UAV, as k-means does, and the actor learns a residual around
            it; in [0, 1 - local_score). 0 turns it off.
        offload_prior: weight λ of ``λ · Σ_m a_offload,m²`` in the actor's loss (the
            deterministic offloading scores, summed over the M MTs, averaged over
            agents; :func:`rl.nets.offload_prior_loss`): pulls the residual around
            the best link towards none, so that the actor leaves k-means'
            offloading only where the critic's gradient outweighs the pull, as
            ``flight_prior`` does for the flight. Needs ``link_prior`` > 0.
        share_prior: weight λ of ``λ · Σ tanh(u_share)²`` in the actor's loss (the
            deterministic share logits, summed over the 3 M share entries,
            averaged over agents; :func:`rl.nets.share_prior_loss`): pulls the
            shares towards equal ones (logit 0), so that the actor leaves them only
            where the critic's gradient outweighs the pull. Learned shares lost
            about 0.4 of return against equal ones at the same decisions under
            ``uavopt-v3`` (docs/history.md). Not with ``allocation`` (no share
            entries); 0 turns it off.
    """

    flight_prior: float = 0.0
    prior_altitude: float | None = -1.0
    link_prior: float = 0.0
    offload_prior: float = 0.0
    share_prior: float = 0.0

    def __post_init__(self) -> None:
        _check(self, non_negative=("flight_prior", "offload_prior", "share_prior"))
        if self.prior_altitude is not None and not -1.0 <= self.prior_altitude <= 1.0:
            raise ConfigError(
                f"prior_altitude must lie in [-1, 1] or be None, got {self.prior_altitude!r}"
            )
        if self.offload_prior and not self.link_prior:
            raise ConfigError(
                "offload_prior needs link_prior > 0 (without the link bias a zero score "
                "is no offloading rule)"
            )


@dataclass(frozen=True)
class DemoConfig:
    """Demonstrations: the solver-taught variants' labelled transitions and
    behaviour cloning (not from scratch) (:attr:`AlgoConfig.demos`)

    Attributes:
        demo: ``None`` (pure reinforcement learning) or ``"kmeans"``: the solver-taught
            variant's demonstrations, from :func:`uavopt.policies.kmeans_hover`
            (flight and offloading; with ``allocation = "kkt"`` the shares of the
            executed demonstration are the exact KKT allocation).
        demo_altitude: the demonstrator's hover altitude in [-1, 1] (-1: z_min, as
            :func:`uavopt.policies.kmeans_hover`; 1: z_max, as
            :func:`uavopt.policies.kmeans_high`; linear between). -1 up to
            ``uavopt-v5``, whose flight prior holds the altitude at z_min too; 1 from
            ``uavopt-v6``, whose learners are left to find the altitude and find
            z_max (docs/history.md), where a z_min demonstration would pull them down.
        demo_steps: transitions at the start during which every transition is
            labelled with the demonstrator's action at its state (DAgger-style: the
            learner's own states too, against the covariate shift of cloning) and a
            share ``demo_fraction`` of the environments executes it (the rest the
            warm-up, then the actor); the labels stay in the replay buffer.
        bc_weight, bc_decay: the behaviour-cloning term of the actor loss
            (TD3+BC-style: ``-Q / mean|Q| + w · BC`` on the labelled transitions of
            each batch), ``w`` falling linearly from ``bc_weight`` to 0 over
            ``bc_decay`` actor updates (0: constant); 0 turns it off.
        bc_pretrain: behaviour-cloning actor updates on the demonstrations alone
            (the warm start), run once when the warm-up ends, before the first
            reinforcement-learning update.
    """

    demo: str | None = None
    demo_altitude: float = -1.0
    demo_steps: int = 0
    demo_fraction: float = 0.5
    bc_weight: float = 0.0
    bc_decay: int = 0
    bc_pretrain: int = 0

    def __post_init__(self) -> None:
        _check(
            self,
            choices={"demo": DEMOS},
            non_negative=("demo_steps", "bc_weight", "bc_decay", "bc_pretrain"),
        )
        if not -1.0 <= self.demo_altitude <= 1.0:
            raise ConfigError(f"demo_altitude must lie in [-1, 1], got {self.demo_altitude!r}")
        if not 0 < self.demo_fraction <= 1:
            raise ConfigError(f"demo_fraction must lie in (0, 1], got {self.demo_fraction!r}")
        if self.demo is None and (self.demo_steps or self.bc_weight or self.bc_pretrain):
            raise ConfigError(
                "demo_steps, bc_weight and bc_pretrain need demonstrations: set demo='kmeans'"
            )


#: The parts of an :class:`AlgoConfig`: its attribute -> the part's class.
PART_TYPES: dict[str, type] = {
    "networks": NetworkConfig,
    "learning": LearningConfig,
    "objective": ObjectiveConfig,
    "exploration": ExplorationConfig,
    "encoding": EncodingConfig,
    "priors": PriorConfig,
    "demos": DemoConfig,
}
#: A flat field's part (:data:`PART_TYPES`' attribute).
PART_OF: dict[str, str] = {
    f.name: part for part, cls in PART_TYPES.items() for f in dataclasses.fields(cls)
}
#: The fields that define the algorithm, beside the parts.
TOP_FIELDS = ("name", "update", "preset")
#: Every field in the flat record's order (``to_dict``, saved policies, run
#: identities): the order of the single flat class this config was before its parts.
FLAT_FIELDS: tuple[str, ...] = (
    "name", "update", "encoder", "han_variant", "allocation", "slot_completion",
    "actor_lr", "critic_lr", "gamma", "tau", "batch_size", "buffer_size", "policy_delay",
    "target_noise", "noise_clip", "explore_noise", "discrete_noise", "preact_penalty",
    "flight_smoothness", "known_cost", "lookahead_cost", "known_penalty_width",
    "gumbel_tau", "init_alpha", "learn_alpha", "hidden", "layers", "han_dim", "han_heads",
    "share_params", "flight", "warmup_shares", "keep_bias", "share_scale", "demo",
    "demo_altitude", "demo_steps", "demo_fraction", "bc_weight", "bc_decay", "bc_pretrain",
    "shaping", "straight_through", "han_skip", "afterstate", "local_score", "flight_prior",
    "prior_altitude", "link_prior", "offload_prior", "share_prior", "flight_reach", "n_step",
    "flight_spread", "mt_head", "observe_all", "offload_scale", "preset", "attend_all",
    "flight_inputs",
)  # fmt: skip


@dataclass(frozen=True, init=False)
class AlgoConfig:
    """One algorithm: its name, update rule and preset, and its parts (defaults are
    the paper's).

    Built from flat field names, ``AlgoConfig("matd3", encoder="mlp", actor_lr=1e-3)``
    (each name belongs to one part, :data:`PART_OF`), or from parts
    (``networks=NetworkConfig(...)``); read by part, ``cfg.networks.hidden``. The
    flat record (:meth:`to_dict`, :meth:`from_dict`) is what saved policies, run
    identities and ``--algo-set`` use; ``dataclasses.replace(cfg, hidden=256)``
    takes flat names too.

    Attributes:
        name: registry name.
        update: ``"td3"`` (twin critics, target smoothing, clipped double-Q, delayed
            actor), ``"ddpg"`` (one critic, no smoothing) or ``"sac"`` (twin critics,
            squashed-Gaussian actor, learned temperature); on-policy (:mod:`rl.ppo`,
            ``uavopt train-scale`` only): ``"mappo"`` (PPO, a centralised value of
            the global state or slot graph) or ``"ippo"`` (PPO, each agent's value
            of its own observation).
        preset: the name of the preset the other fields came from (a record;
            ``"custom"`` once a field is overridden).
        networks: :class:`NetworkConfig`.
        learning: :class:`LearningConfig` (the update rule's settings).
        objective: :class:`ObjectiveConfig`.
        exploration: :class:`ExplorationConfig`.
        encoding: :class:`EncodingConfig` (action encoding and observation).
        priors: :class:`PriorConfig` (heuristic priors).
        demos: :class:`DemoConfig` (demonstrations).
    """

    name: str
    update: str = "td3"
    preset: str = "paper"
    networks: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    learning: LearningConfig = dataclasses.field(default_factory=LearningConfig)
    objective: ObjectiveConfig = dataclasses.field(default_factory=ObjectiveConfig)
    exploration: ExplorationConfig = dataclasses.field(default_factory=ExplorationConfig)
    encoding: EncodingConfig = dataclasses.field(default_factory=EncodingConfig)
    priors: PriorConfig = dataclasses.field(default_factory=PriorConfig)
    demos: DemoConfig = dataclasses.field(default_factory=DemoConfig)

    #: Fields earlier versions had, each with the value that left it off: a saved
    #: policy, record or checkpoint that has one at that value loads (the field is
    #: dropped, :meth:`from_dict`); at any other value it is refused, naming it.
    #: Set by no preset and by no reported result (docs/history.md).
    REMOVED_FIELDS: ClassVar[dict[str, Any]] = {
        "critic_norm": False,
        "decision_features": False,
        "reward_head": False,
    }

    def __init__(
        self, name: str, update: str = "td3", preset: str = "paper", **fields: Any
    ) -> None:
        parts = {k: fields.pop(k) for k in PART_TYPES if k in fields}
        unknown = sorted(set(fields) - set(PART_OF))
        if unknown:
            raise ConfigError(f"unknown config keys {unknown}; known: {sorted(FLAT_FIELDS)}")
        for part, cls in PART_TYPES.items():
            given = {k: v for k, v in fields.items() if PART_OF[k] == part}
            base = parts.get(part)
            if base is None:
                value = cls(**given)
            elif not isinstance(base, cls):
                raise ConfigError(f"{part} must be a {cls.__name__}, got {type(base).__name__}")
            else:
                value = dataclasses.replace(base, **given) if given else base
            object.__setattr__(self, part, value)
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "update", update)
        object.__setattr__(self, "preset", preset)
        self.__post_init__()

    def __post_init__(self) -> None:
        """The checks that read two parts (each part checks its own fields)."""
        allowed = ("td3", "ddpg", "sac", *ON_POLICY_UPDATES)
        if self.update not in allowed:
            raise ConfigError(f"update must be one of {allowed}, got {self.update!r}")
        enc, pri = self.encoding, self.priors
        if self.networks.afterstate and enc.flight == "velocity":
            raise ConfigError(
                "afterstate needs flight='waypoint', 'centroid' or 'voronoi', not 'velocity'"
            )
        if not 0.0 <= pri.link_prior < 1.0 - enc.local_score:
            raise ConfigError(
                f"link_prior must lie in [0, 1 - local_score) = [0, {1.0 - enc.local_score:g}) "
                f"(every decision stays representable), got {pri.link_prior!r}"
            )
        if pri.share_prior and enc.allocation is not None:
            raise ConfigError(
                f"share_prior needs learned shares; allocation={enc.allocation!r} sets them "
                "(set share_prior to 0)"
            )
        if enc.attend_all and not (self.networks.encoder == "han" and enc.observe_all):
            raise ConfigError(
                "attend_all needs encoder='han' and observe_all=True (the attention then "
                f"takes every observed MT); got encoder={self.networks.encoder!r}, "
                f"observe_all={enc.observe_all!r}"
            )
        if pri.flight_prior and enc.flight not in ("voronoi", "kmeans"):
            raise ConfigError(
                f"flight_prior needs flight='voronoi' or 'kmeans', not {enc.flight!r} "
                "(their zero offset is the k-means flight; the centroid encoding's sends "
                "UAVs that cover the same MTs to one point)"
            )

    @property
    def twin(self) -> bool:
        """Two critics (clipped double-Q)."""
        return self.update in ("td3", "sac")

    def get(self, key: str) -> Any:
        """The value of the flat field ``key`` (a top field or one of a part's)."""
        if key in TOP_FIELDS:
            return getattr(self, key)
        if key not in PART_OF:
            raise ConfigError(f"unknown config key {key!r}; known: {sorted(FLAT_FIELDS)}")
        return getattr(getattr(self, PART_OF[key]), key)

    def to_dict(self) -> dict[str, Any]:
        """The flat record: every field by name, in :data:`FLAT_FIELDS`' order."""
        return {k: self.get(k) for k in FLAT_FIELDS}

    def parts(self) -> dict[str, dict[str, Any]]:
        """The fields by part (:data:`CONFIG_PARTS`): part name -> {field: value}."""
        return {part: {k: self.get(k) for k in keys} for part, keys in CONFIG_PARTS.items()}

    @classmethod
    def field_defaults(cls) -> dict[str, Any]:
        """Every flat field but ``name`` with its default (its type's witness)."""
        out = {f.name: f.default for f in dataclasses.fields(cls) if f.name in TOP_FIELDS[1:]}
        for part in PART_TYPES.values():
            for f in dataclasses.fields(part):
                out[f.name] = f.default
        return out

    @classmethod
    def without_removed(cls, d: dict[str, Any]) -> dict[str, Any]:
        """``d`` (a saved config's fields) without the :attr:`REMOVED_FIELDS` at their
        off value.

        Raises:
            ConfigError: a removed field at another value (what it made cannot be
                rebuilt).
        """
        on = {k: d[k] for k, off in cls.REMOVED_FIELDS.items() if k in d and d[k] != off}
        if on:
            raise ConfigError(
                f"{on}: removed from AlgoConfig (no preset or result used them; "
                "docs/history.md); this was made by an earlier version"
            )
        return {k: v for k, v in d.items() if k not in cls.REMOVED_FIELDS}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "AlgoConfig":
        d = cls.without_removed(d)
        unknown = sorted(set(d) - set(FLAT_FIELDS))
        if unknown:
            raise ConfigError(f"unknown config keys {unknown}; known: {sorted(FLAT_FIELDS)}")
        return cls(**d)


#: The parts of :class:`AlgoConfig`, each field in exactly one (tested): what defines
#: the algorithm, its networks, its update rule's settings, what the learner optimises
#: beside the environment's reward, its exploration, the action encoding and
#: observation, and the two kinds of help that make a policy not from scratch
#: (heuristic priors, demonstrations; :func:`rl.scale_config.heuristic_prior`).
CONFIG_PARTS: dict[str, tuple[str, ...]] = {
    "algorithm": TOP_FIELDS,
    **{part: tuple(f.name for f in dataclasses.fields(cls)) for part, cls in PART_TYPES.items()},
}

#: What makes a variant solver-taught: k-means demonstrations (DAgger labels) on the
#: first 40 000 transitions, a behaviour-cloning warm start and a TD3+BC term decaying
#: over 20 000 actor updates.
TAUGHT: dict[str, Any] = dict(
    demo="kmeans", demo_steps=40_000, bc_pretrain=2_000, bc_weight=1.0, bc_decay=20_000
)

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
        # the slot hybrid: HAN-MATD3 flies, the slot solver decides each slot (MPC's
        # per-slot completion under a learned trajectory)
        AlgoConfig("slot-han-matd3", allocation="slot"),
        # the solver-taught variant: the hybrid (exact KKT shares) with k-means
        # demonstrations in the replay buffer and a decaying behaviour-cloning term
        AlgoConfig("taught-han-matd3", allocation="kkt", flight="centroid", **TAUGHT),
        # the solver-taught slot hybrid: the slot hybrid taught the same way, under the
        # preset's flight encoding (the centroid one above contradicts the flight
        # prior of uavopt-v2 and later)
        AlgoConfig("taught-slot-han-matd3", allocation="slot", **TAUGHT),
    )
}

#: The on-policy learners (:mod:`rl.ppo`, ``uavopt train-scale`` only), apart from
#: :data:`ALGORITHMS`, whose entries the off-policy trainers run: MAPPO and IPPO on
#: the flat observation and global state (MLP) or on the ego graph and slot graph
#: (HAN).
ON_POLICY: dict[str, AlgoConfig] = {
    c.name: c
    for c in (
        AlgoConfig("mappo", update="mappo", encoder="mlp"),
        AlgoConfig("ippo", update="ippo", encoder="mlp"),
        AlgoConfig("han-mappo", update="mappo"),
        AlgoConfig("han-ippo", update="ippo"),
    )
}


#: Hyper-parameter presets: ``{"algo": AlgoConfig fields, "train": TrainConfig
#: fields}``, applied to every algorithm alike (measured in docs/history.md).
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {"algo": {}, "train": {"num_envs": 8, "updates_per_iter": 1, "warmup": 5_000}},
    "uavopt-v1": {
        "algo": {
            "flight": "waypoint",
            "warmup_shares": "equal",
            "keep_bias": 3.0,
            "share_scale": 1.0,
            "straight_through": True,
            "han_skip": True,
            "afterstate": True,
            "gamma": 0.95,
            "tau": 0.01,
        },
        "train": {"num_envs": 16, "updates_per_iter": 4, "warmup": 5_000},
    },
    # uavopt-v1 around the k-means prior: the flight an offset from the Voronoi
    # centroid pulled to no offset, serving every covered MT, shares near equal
    "uavopt-v2": {
        "algo": {
            "flight": "voronoi",
            "flight_prior": 1.0,
            "local_score": -1.0,
            "warmup_shares": "equal",
            "keep_bias": 3.0,
            "share_scale": 0.25,
            "straight_through": True,
            "han_skip": True,
            "afterstate": True,
            "gamma": 0.95,
            "tau": 0.01,
        },
        "train": {"num_envs": 16, "updates_per_iter": 4, "warmup": 5_000},
    },
}
# uavopt-v2 around the k-means heuristic itself: the flight an offset from the UAV's
# converged k-means centroid, the offloading a residual around each MT's best-SINR
# link, both pulled to no offset
PRESETS["uavopt-v3"] = {
    "algo": {
        **PRESETS["uavopt-v2"]["algo"],
        "flight": "kmeans",
        "link_prior": 1.5,
        "offload_prior": 1.0,
    },
    "train": dict(PRESETS["uavopt-v2"]["train"]),
}
# uavopt-v3 with the shares pulled towards equal ones as well (docs/history.md)
PRESETS["uavopt-v4"] = {
    "algo": {**PRESETS["uavopt-v3"]["algo"], "share_prior": 1.0},
    "train": dict(PRESETS["uavopt-v3"]["train"]),
}
# uavopt-v4 with the offset flight a local correction: offsets up to 0.1 R_U2M (50 m on
# calibrated-v1) instead of R_U2M (docs/history.md)
PRESETS["uavopt-v5"] = {
    "algo": {**PRESETS["uavopt-v4"]["algo"], "flight_reach": 0.1},
    "train": dict(PRESETS["uavopt-v4"]["train"]),
}
# uavopt-v5 with the altitude out of the flight prior: the k-means prior pulls the
# horizontal offset only; v5's pull to z_min held the altitude action saturated
# (docs/history.md). The solver-taught variants' demonstrator hovers at z_max
# (kmeans-high), where the v6 learners go (demo_altitude only acts with demo set;
# added before any taught v6 run)
PRESETS["uavopt-v6"] = {
    "algo": {**PRESETS["uavopt-v5"]["algo"], "prior_altitude": None, "demo_altitude": 1.0},
    "train": dict(PRESETS["uavopt-v5"]["train"]),
}
# from scratch at scale (rl.scale, ``uavopt train-scale``): no heuristic prior in the
# action encoding (waypoint flight whose zero output spreads the UAVs by agent
# identity, the paper's offloading decoding), large batches, 512 scenarios per step
PRESETS["scratch-v1"] = {
    "algo": {
        **PRESETS["uavopt-v1"]["algo"],
        "flight_spread": 0.5,
        "batch_size": 2048,
        "actor_lr": 3e-4,
    },
    "train": {"num_envs": 512, "updates_per_iter": 5, "warmup": 5120},
}
DEFAULT_PRESET = "uavopt-v1"


def _preset(preset: str) -> dict[str, dict[str, Any]]:
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[preset]


def get_config(name: str, preset: str = DEFAULT_PRESET, **overrides: Any) -> AlgoConfig:
    """The registered config ``name`` under a preset, with some fields replaced.

    The preset's hyper-parameters apply to every algorithm, except where a registry
    entry sets a field itself (encoder, update rule, the taught variant's flight
    encoding, ...): that choice defines the algorithm and wins (a preset's
    ``share_prior`` does not apply where ``allocation`` sets the shares); then
    ``overrides``.
    ``preset`` records the preset's name, or ``"custom"`` when an override changes
    one of its values.

    Raises:
        ConfigError: an unknown name, preset or key, or a bad value.
    """
    registry = ON_POLICY if name in ON_POLICY else ALGORITHMS
    if name not in registry:
        raise ConfigError(
            f"unknown algorithm {name!r}; choose one of {sorted([*ALGORITHMS, *ON_POLICY])}"
        )
    base = registry[name].to_dict()
    bad = sorted(set(overrides) - set(base))
    if bad:
        raise ConfigError(f"unknown config keys {bad}; known: {sorted(base)}")
    # the registry entry's own choices (fields it sets away from the defaults) win
    # over the preset's: they define the algorithm
    defaults = AlgoConfig(name).to_dict()
    own = {k: v for k, v in base.items() if v != defaults[k]}
    merged = {**base, **_preset(preset)["algo"], **own, "preset": preset}
    if merged["allocation"] is not None:  # no learned shares: nothing to pull
        merged["share_prior"] = 0.0
    if merged["update"] in ON_POLICY_UPDATES:  # a value of the state reads no action
        merged.update(afterstate=False)
    changed = any(k != "preset" and merged.get(k) != v for k, v in overrides.items())
    merged.update(overrides)
    if changed and "preset" not in overrides:
        merged["preset"] = "custom"
    return AlgoConfig.from_dict(merged)


def train_overrides(preset: str = DEFAULT_PRESET) -> dict[str, Any]:
    """The :class:`rl.train.TrainConfig` fields a preset sets."""
    return dict(_preset(preset)["train"])


@dataclass(frozen=True)
class TrainConfig:
    """How long and how a run trains (the algorithm is an :class:`AlgoConfig`).

    Attributes:
        steps: environment transitions in total (rounded up to whole iterations).
        num_envs: environments stepped together (B).
        warmup: transitions of uniform random actions before the first update.
        updates_per_iter: gradient updates per iteration (per B transitions).
        eval_every: transitions between evaluations (and one at the end).
        eval_seeds: episode seeds of every evaluation (fixed, disjoint from training).
        eval_horizon: slots per evaluation episode (default the scenario's T).
        horizon: slots per training episode (default T).
        checkpoint_every: transitions between checkpoints (and one at the end).
        device: torch device of the learner (``"cpu"``, ``"cuda"``).
        threads: torch CPU threads (0 leaves torch's default).
        tensorboard: also write TensorBoard events to ``out/tb`` (needs the
            ``tensorboard`` extra; without it, an error before training).
        randomize: ``{parameter: (lo, hi)}``: each training episode draws these
            scenario parameters (:class:`uavopt.randomize.ScenarioRanges` around the
            run's scenario; ``n_mt`` pads the networks to its largest M), so that
            one policy serves a sweep's grid; ``None`` (default): the scenario as
            it is. Evaluations stay on the run's scenario itself.
    """

    steps: int = 200_000
    num_envs: int = 8
    warmup: int = 5_000
    updates_per_iter: int = 1
    eval_every: int = 20_000
    eval_seeds: tuple[int, ...] = (1000, 1001, 1002)
    eval_horizon: int | None = None
    horizon: int | None = None
    checkpoint_every: int = 20_000
    device: str = "cpu"
    threads: int = 1
    tensorboard: bool = False
    randomize: dict[str, tuple[float, float]] | None = None

    def __post_init__(self) -> None:
        for key in ("steps", "num_envs", "updates_per_iter", "eval_every", "checkpoint_every"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")
        if self.warmup < 0:
            raise ValueError(f"warmup must be >= 0, got {self.warmup}")
        for key in ("eval_horizon", "horizon"):
            if getattr(self, key) is not None and getattr(self, key) < 1:
                raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")
        object.__setattr__(self, "eval_seeds", tuple(int(s) for s in self.eval_seeds))
        if self.randomize is not None:
            from uavopt.randomize import parse_ranges

            object.__setattr__(self, "randomize", dict(parse_ranges(self.randomize)))
