"""Actors, critics and the actor's action head, shared by every algorithm.

Shapes: ``...`` is any batch shape, ``N`` agents (UAVs), ``A`` the actor's action
width (:attr:`Dims.act_dim`). Agents are a tensor axis everywhere: per-agent weights
are stacked (``(G, in, out)``, one matmul for all agents), and the twin critics are
one network with an ensemble axis of 2 on its head.

CTDE: :class:`Actor` maps each agent's own observation to its action (agent ``i``'s
output depends on ``obs[..., i, :]`` alone); :class:`Critic` reads the global state
(or the slot graph) and the joint action. With one team reward for every agent
(SPEC §9) the agents' centralised critics estimate the same value, so one (twin)
critic serves all of them.

About 590 lines: the actors, the critics, the squashing of actions and the
priors' losses all read the same action layout.
"""

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from uavopt.env.actions import FLIGHT_ENCODINGS, ActionLayout, flight_target
from uavopt.env.observe import (
    OBS_MT_FEATURES,
    OBS_NEIGHBOUR_FEATURES,
    UAV_FEATURES,
    HeteroGraph,
)

from .config import AlgoConfig
from .han import EGO_DIMS, GRAPH_DIMS, HANEncoder, global_neighbourhood, local_neighbourhood

__all__ = [
    "GRAPH_FIELDS",
    "Actor",
    "Critic",
    "Dims",
    "StackedMLP",
    "action_mask",
    "bc_loss",
    "keep_bias",
    "layout_of",
    "spread_offset",
    "squash",
    "warmup_actions",
]

#: The :class:`HeteroGraph` fields a HAN critic reads (stored in the replay buffer).
GRAPH_FIELDS = HeteroGraph._fields
LOG_STD_MIN, LOG_STD_MAX = -5.0, 1.0


@dataclass(frozen=True)
class Dims:
    """Sizes of a scenario as the networks see them.

    Attributes:
        n_uav, n_mt: N and M.
        obs_dim: 8 + 4 (N-1) + 7 M; state_dim: 8 N + 3 M + 2 N M + N².
        allocate: the shares come from ``solvers.allocate`` (hybrid), so the actor
            emits only flight, offloading and migration.
        geometry: what :func:`afterstate_features` needs of the scenario, ``(L,
            z_min, z_max, v_max dt, R_U2M, flight)`` [m; flight: the index of the
            encoding in :data:`uavopt.env.actions.FLIGHT_ENCODINGS`, 0.0 waypoint,
            1.0 centroid, 3.0 voronoi]; ``None`` without them.
        padded: trained on randomised scenarios (:class:`uavopt.randomize.
            ScenarioRanges`): ``n_mt`` is the largest M, observations and states
            are padded to it (:func:`uavopt.env.observe.pad_obs`, ``pad_state``,
            whose last M entries say which MTs are real) and the entries of the
            padding's MTs in an action are zeroed before a critic reads them
            (:func:`action_mask`).
        m_min: the least M of a padded policy's training range (``n_mt``'s lower
            end; ``n_mt`` itself when M was not drawn): the policy serves M in
            ``m_min..n_mt``.
    """

    n_uav: int
    n_mt: int
    obs_dim: int
    state_dim: int
    allocate: bool = False
    geometry: tuple[float, ...] | None = None
    padded: bool = False
    m_min: int | None = None

    @property
    def env_dim(self) -> int:
        """The environment's action width 3 + M (4 + N)."""
        return 3 + self.n_mt * (4 + self.n_uav)

    @property
    def act_dim(self) -> int:
        """The actor's action width: the environment's, less the 3 M share logits
        when the hybrid allocates them."""
        return self.env_dim - (3 * self.n_mt if self.allocate else 0)

    def to_env(self, action: torch.Tensor) -> torch.Tensor:
        """Actor actions ``(..., N, act_dim)`` -> environment actions ``(..., N,
        env_dim)`` (zeros for the share logits the hybrid does not emit)."""
        pad = self.env_dim - self.act_dim
        return F.pad(action, (0, pad)) if pad else action


def full_precision(like: torch.Tensor) -> Any:
    """A context that turns :func:`torch.autocast` off on ``like``'s device: the
    output layers compute in float32 under a mixed-precision update
    (:attr:`rl.scale_config.ScaleConfig.precision`), so that a value or an action
    keeps float32 resolution; without autocast it changes nothing."""
    return torch.autocast(like.device.type, enabled=False)


class StackedMLP(nn.Module):
    """``G`` independent MLPs evaluated as one: ``(..., G, in) -> (..., G, out)``.

    With ``groups = 1`` the single MLP is applied to every entry of the ``G`` axis
    (shared parameters). Hidden layers are ReLU.
    """

    def __init__(self, groups: int, d_in: int, hidden: int, layers: int, d_out: int) -> None:
        super().__init__()
        if layers < 1:  # an input layer and an output layer at least
            raise ValueError(f"layers must be >= 1 (hidden layers), got {layers}")
        sizes = [d_in] + [hidden] * layers + [d_out]
        self.groups = groups
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(a)  # torch.nn.Linear's default initialisation
            self.weights.append(nn.Parameter(torch.empty(groups, a, b).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(groups, b).uniform_(-bound, bound)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        layers = list(zip(self.weights, self.biases, strict=True))
        w_out, b_out = layers[-1]
        if self.groups == 1:
            lead, flat = x.shape[:-1], x.reshape(-1, x.shape[-1])
            for w, b in layers[:-1]:
                flat = F.relu(torch.addmm(b[0], flat, w[0]))
            with full_precision(flat):
                flat = torch.addmm(b_out[0], flat.to(w_out.dtype), w_out[0])
            return flat.reshape(*lead, -1)
        # (G, B, features) through every layer: one bmm per layer, no weight copies
        batch = x.shape[:-2]
        h = x.reshape(-1, self.groups, x.shape[-1]).transpose(0, 1)
        for w, b in layers[:-1]:
            # ReLU in place: the product's backward does not read it
            h = torch.baddbmm(b.unsqueeze(1), h, w).relu_()
        with full_precision(h):
            h = torch.baddbmm(b_out.unsqueeze(1), h.to(w_out.dtype), w_out)
        return h.transpose(0, 1).reshape(*batch, self.groups, -1)

    def forward_shared(
        self, parts: Sequence[torch.Tensor], members: int | None = None
    ) -> torch.Tensor:
        """Every MLP (or the first ``members``) on one shared input given in parts:
        ``(B, in_1), (B, in_2), ...`` whose concatenation is the input -> ``(B, G,
        out)``. The first layer takes each part through its own rows of the weights,
        so a part that needs no gradient (data, or a detached embedding) costs none.
        """
        g = self.groups if members is None else members
        ws, bs = list(self.weights), list(self.biases)
        if g != self.groups:
            ws, bs = [w[:g] for w in ws], [b[:g] for b in bs]
        widths = [x.shape[-1] for x in parts]
        if sum(widths) != ws[0].shape[1]:
            raise ValueError(f"input parts of width {sum(widths)}, the MLP reads {ws[0].shape[1]}")
        # split, not sliced: the backward concatenates the parts' gradients, no zero fill
        h = bs[0].unsqueeze(1)
        for x, w in zip(parts, ws[0].split(widths, dim=1), strict=True):
            h = torch.baddbmm(h, x.unsqueeze(0).expand(g, -1, -1), w)
        for w, b in zip(ws[1:-1], bs[1:-1], strict=True):
            h = torch.baddbmm(b.unsqueeze(1), h.relu_(), w)
        with full_precision(h):
            h = torch.baddbmm(bs[-1].unsqueeze(1), h.relu_().to(ws[-1].dtype), ws[-1])
        return h.transpose(0, 1)


def _flat(x: torch.Tensor, keep: int) -> tuple[torch.Tensor, tuple[int, ...]]:
    """Flatten the batch axes in front of the last ``keep`` axes (matmuls on 2-D+)."""
    batch = tuple(x.shape[: x.ndim - keep])
    return x.reshape(-1, *x.shape[x.ndim - keep :]), batch


class Actor(nn.Module):
    """Decentralised actors: ``obs (..., N, obs_dim) -> (..., N, out)`` pre-activations.

    ``out`` is ``act_dim`` (``2 act_dim`` for SAC: mean and log-std). With the HAN
    encoder each agent's ego graph (:func:`rl.han.local_neighbourhood`) is encoded by
    a HAN shared by all agents; the head is per agent unless ``share_params``.
    """

    def __init__(self, cfg: AlgoConfig, dims: Dims) -> None:
        super().__init__()
        self.cfg, self.dims = cfg, dims
        self.enc: HANEncoder | None = None
        feat = dims.obs_dim
        if cfg.networks.encoder == "han":
            self.enc = HANEncoder(
                *EGO_DIMS, cfg.networks.han_dim, cfg.networks.han_heads, cfg.networks.han_variant
            )
            feat = cfg.networks.han_dim + (dims.obs_dim if cfg.networks.han_skip else 0)
        out = dims.act_dim * (2 if cfg.update == "sac" else 1)
        groups = 1 if cfg.networks.share_params else dims.n_uav
        feat += dims.n_uav if cfg.networks.share_params else 0
        self.mt_head: StackedMLP | None = None
        if cfg.networks.mt_head:  # the flat head: flight and a context; a head shared by the MTs
            halves = 2 if cfg.update == "sac" else 1  # SAC: means, then log-stds
            out = 3 * halves + cfg.networks.mt_head
            width = halves * mt_entries(dims)
            d_mt = cfg.networks.mt_head + len(OBS_MT_FEATURES)
            self.mt_head = StackedMLP(
                groups, d_mt, cfg.networks.mt_head, cfg.networks.layers, width
            )
        self.head = StackedMLP(groups, feat, cfg.networks.hidden, cfg.networks.layers, out)
        self.flight_head: StackedMLP | None = None
        if cfg.networks.flight_inputs == "positions":  # the flight on the geometry alone
            cols = position_columns(dims)
            self.register_buffer("flight_cols", cols, persistent=False)
            d_in = len(cols) + (dims.n_uav if cfg.networks.share_params else 0)
            halves = 2 if cfg.update == "sac" else 1
            self.flight_head = StackedMLP(
                groups, d_in, cfg.networks.hidden, cfg.networks.layers, 3 * halves
            )
        if cfg.encoding.flight_spread:  # derived from the config: not part of the weights
            self.register_buffer("spread", spread_offset(cfg, dims), persistent=False)
        else:
            self.spread = None

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x, batch = _flat(obs, 2)
        raw = x
        if self.enc is not None:
            nb = local_neighbourhood(x, self.dims.n_uav, self.dims.n_mt,
                                     self.cfg.encoding.attend_all)  # fmt: skip
            h = self.enc(nb).squeeze(-2)
            # han_skip: the head also reads the observation itself (MTs by index)
            x = torch.cat([h, x], dim=-1) if self.cfg.networks.han_skip else h
        if self.cfg.networks.share_params:
            eye = torch.eye(self.dims.n_uav, dtype=x.dtype, device=x.device)
            x = torch.cat([x, eye.expand(x.shape[0], -1, -1)], dim=-1)
        y = self.head(x)
        if self.flight_head is not None:
            y = self.own_flight(y, raw)
        if self.mt_head is not None:
            y = self.per_mt(y, raw)
        if self.spread is not None:
            y = y + self.spread
        return y.reshape(*batch, *y.shape[1:])

    def own_flight(self, y: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """The head's output ``y (B, N, out)`` with its flight entries (x, y, z of the
        action; SAC: of the means and of the log-stds) taken from the flight head
        on the observations' geometry ``obs (B, N, obs_dim)``
        (:attr:`rl.config.NetworkConfig.flight_inputs`)."""
        x = obs.index_select(-1, self.flight_cols)
        if self.cfg.networks.share_params:
            eye = torch.eye(self.dims.n_uav, dtype=x.dtype, device=x.device)
            x = torch.cat([x, eye.expand(x.shape[0], -1, -1)], dim=-1)
        f = self.flight_head(x).to(y.dtype)  # (B, N, 3 h)
        halves = 2 if self.cfg.update == "sac" else 1
        if self.mt_head is not None:  # y: the flight (3 h), then the MTs' context
            return torch.cat([f, y[..., 3 * halves :]], dim=-1)
        parts = []
        for part, fp in zip(y.chunk(halves, -1), f.chunk(halves, -1), strict=True):
            parts += [fp, part[..., 3:]]
        return torch.cat(parts, dim=-1)

    def per_mt(self, y: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """The flat head's flight and context ``y (B, N, 3 h + C)`` and the
        observations ``(B, N, obs_dim)`` -> ``(B, N, h act_dim)`` pre-activations in
        the action layout (:class:`uavopt.env.actions.ActionLayout`; ``h = 2`` for
        SAC's means and log-stds), MT m's entries from the per-MT head."""
        n, m = self.dims.n_uav, self.dims.n_mt
        halves = 2 if self.cfg.update == "sac" else 1
        flight, ctx = y[..., : 3 * halves], y[..., 3 * halves :]
        mts = obs[..., self.dims.obs_dim - len(OBS_MT_FEATURES) * m :].unflatten(-1, (m, -1))
        pair = torch.cat([ctx[:, :, None, :].expand(-1, -1, m, -1), mts], dim=-1)
        # (B, M, N, in): the MTs a batch axis, the agents the head's groups
        per = self.mt_head(pair.transpose(1, 2)).transpose(1, 2)  # (B, N, M, h w)
        out = []
        for h, p in zip(flight.chunk(halves, -1), per.chunk(halves, -1), strict=True):
            out += [h, p[..., 0], p[..., 1 : 1 + n].flatten(-2)]
            out += [p[..., k] for k in range(1 + n, p.shape[-1])]  # bw, bw_mig, cpu
        return torch.cat(out, dim=-1)


def position_columns(dims: Dims) -> torch.Tensor:
    """The observation's geometry entries ``(K,)`` int64, read by the flight head of
    ``flight_inputs="positions"``: the agent's x, y, z and battery, every other UAV's
    block (mask, offset) and every MT's mask and offset (dx, dy, dz); not its task,
    gain or P_LoS, nor the velocities."""
    u, b, c = len(UAV_FEATURES), len(OBS_NEIGHBOUR_FEATURES), len(OBS_MT_FEATURES)
    own = [UAV_FEATURES.index(k) for k in ("x", "y", "z", "battery")]
    nb = list(range(u, u + b * (dims.n_uav - 1)))
    start = u + b * (dims.n_uav - 1)
    keep = [OBS_MT_FEATURES.index(k) for k in ("mask", "dx", "dy", "dz")]
    mts = [start + m * c + k for m in range(dims.n_mt) for k in keep]
    cols = torch.tensor(own + nb + mts, dtype=torch.int64)
    if int(cols.max()) >= dims.obs_dim:
        raise ValueError(f"observation of width {dims.obs_dim} has no entry {int(cols.max())}")
    return cols


def mt_entries(dims: Dims) -> int:
    """Action entries per MT: the offloading score, N migration logits and, unless
    the hybrid allocates them, the three share logits (bw, bw_mig, cpu)."""
    return 1 + dims.n_uav + (0 if dims.allocate else 3)


def spread_offset(cfg: AlgoConfig, dims: Dims) -> torch.Tensor:
    """``(N, out)`` the pre-activation offset of :attr:`EncodingConfig.flight_spread`:
    ``atanh`` of agent ``i``'s waypoint ``ρ (cos 2π i / N, sin 2π i / N)`` in the
    waypoint encoding's [-1, 1] coordinates on the flight's (x, y) entries (the
    altitude entry 0: mid altitude), 0 on every other entry (SAC: on the means)."""
    n = dims.n_uav
    out = dims.act_dim * (2 if cfg.update == "sac" else 1)
    angle = 2 * math.pi * torch.arange(n, dtype=torch.float64) / n
    point = cfg.encoding.flight_spread * torch.stack([angle.cos(), angle.sin()], -1)
    offset = torch.zeros(n, out, dtype=torch.float64)
    offset[:, :2] = torch.atanh(point)
    return offset.float()


class Critic(nn.Module):
    """Centralised critics: ``(inputs, action (..., N, act_dim)) -> (..., E)``.

    ``E = 2`` (twin, one network with an ensemble head sharing the encoder) for TD3
    and SAC, 1 for DDPG. ``inputs`` holds ``"state" (..., state_dim)`` for the MLP
    encoder or the :data:`GRAPH_FIELDS` of the slot graph for HAN, whose N UAV
    embeddings are concatenated with the joint action.
    """

    def __init__(self, cfg: AlgoConfig, dims: Dims) -> None:
        super().__init__()
        self.cfg, self.dims = cfg, dims
        self.enc: HANEncoder | None = None
        feat = dims.state_dim
        if cfg.networks.encoder == "han":
            self.enc = HANEncoder(
                *GRAPH_DIMS, cfg.networks.han_dim, cfg.networks.han_heads, cfg.networks.han_variant
            )
            feat = dims.n_uav * cfg.networks.han_dim + (
                dims.state_dim if cfg.networks.han_skip else 0
            )
            if (
                dims.padded and not cfg.networks.han_skip
            ):  # the MT validity (the state ends with it)
                feat += dims.n_mt
        self.ensemble = 2 if cfg.twin else 1
        if cfg.networks.afterstate:
            if dims.geometry is None:
                raise ValueError("afterstate features need Dims.geometry (rl.train.dims_of)")
            feat += afterstate_dim(dims)
        d_in = feat + dims.n_uav * dims.act_dim
        self.head = StackedMLP(self.ensemble, d_in, cfg.networks.hidden, cfg.networks.layers, 1)

    def prepare(self, inputs: dict[str, torch.Tensor]) -> Any:
        """What :meth:`embed` reads, from the inputs alone (data, no parameters; batch
        axes flattened): the packed slot graph (:meth:`rl.han.HANEncoder.pack`) or
        the ``(B, state_dim)`` state. Build it once to evaluate a batch several
        times (a learner's critic and actor steps)."""
        if self.enc is None:
            return inputs["state"].reshape(-1, self.dims.state_dim)
        ref = inputs[GRAPH_FIELDS[0]]
        lead = ref.ndim - 2  # uav_x is (..., N, 8)
        g = HeteroGraph(*(inputs[k].reshape(-1, *inputs[k].shape[lead:]) for k in GRAPH_FIELDS))
        packed = self.enc.pack(global_neighbourhood(g))
        if self.cfg.networks.han_skip:
            return packed, inputs["state"].reshape(-1, self.dims.state_dim)
        if self.dims.padded:  # the padding's validity, which the head masks actions by
            return packed, g.mt_mask.to(g.uav_x.dtype)
        return packed

    def embed(self, prepared: Any) -> torch.Tensor:
        """The ``(B, feat)`` features the head reads besides the action."""
        if self.enc is None:
            return prepared
        if self.cfg.networks.han_skip or self.dims.padded:  # the global state (or the MT
            packed, tail = prepared  # validity) beside the UAV embeddings
            return torch.cat([self.enc(packed).flatten(-2), tail], dim=-1)
        return self.enc(prepared).flatten(-2)

    def value(
        self, x: torch.Tensor, action: torch.Tensor, members: int | None = None
    ) -> torch.Tensor:
        """``(B, E)`` values of features ``x (B, feat)`` (:meth:`embed`) and actions
        ``(B, N, act_dim)``; with ``members = k`` only the first ``k`` ensemble heads
        (``(B, k)``, e.g. TD3's actor loss reads Q1 alone)."""
        state = x[:, -self.dims.state_dim :]  # with these features x ends with the state
        if self.dims.padded:  # the padding's MTs have no action: x ends with the MT
            # validity (pad_state's last block, or the graph's mt_mask without a state)
            action = action * action_mask(self.dims, x[:, -self.dims.n_mt :])
        parts = [x]
        if self.cfg.networks.afterstate:
            parts.append(afterstate_features(self.dims, state, action))
        parts.append(action.reshape(action.shape[0], -1))
        return self.head.forward_shared(parts, members).squeeze(-1)

    def forward(self, inputs: dict[str, torch.Tensor], action: torch.Tensor) -> torch.Tensor:
        a, batch = _flat(action, 2)
        q = self.value(self.embed(self.prepare(inputs)), a)
        return q.reshape(*batch, self.ensemble)


def afterstate_dim(dims: Dims) -> int:
    """Width of :func:`afterstate_features`: 3 N + 2 N M."""
    return 3 * dims.n_uav + 2 * dims.n_uav * dims.n_mt


def action_mask(dims: Dims, valid: torch.Tensor) -> torch.Tensor:
    """``(B, 1, act_dim)`` 1 on the entries of an action that belong to real MTs
    (and the flight), 0 on the padding's, from ``valid (B, M_max)`` (1 real, 0
    padding; the last entries of a :func:`uavopt.env.observe.pad_state` state), in
    the layout of :data:`uavopt.env.actions.ActionLayout.slices`."""
    n, b = dims.n_uav, valid.shape[0]
    blocks = [torch.ones(b, 3, dtype=valid.dtype, device=valid.device), valid]
    blocks.append(valid.repeat_interleave(n, dim=-1))  # migration, MT-major (M, N)
    if not dims.allocate:
        blocks += [valid, valid, valid]  # bw, bw_mig, cpu
    return torch.cat(blocks, -1)[:, None, : dims.act_dim]


def afterstate_features(dims: Dims, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``(B, 3 N + 2 N M)`` what the flight part of ``action (B, N, A)`` does to the
    geometry, from the global state ``(B, state_dim)`` (:func:`uavopt.env.observe.
    global_state` layout): each UAV's position after the move (the waypoint,
    centroid or voronoi target of :func:`uavopt.env.actions.flight_target` flown to
    at most v_max dt;
    normalised like the state), and for every (UAV, MT) pair the distance after
    the move / R_U2M and the sine of the elevation, MTs where they are now. The
    flight's effect on the channel appears in the slot after the move, so without
    these a critic must learn the kinematics to tell flying towards the MTs from
    flying away; differentiable in the action (the actor's gradient reaches the
    flight through them)."""
    n, m = dims.n_uav, dims.n_mt
    side, z_min, z_max, step, reach, flight = dims.geometry
    b = state.shape[0]
    uav = state[:, : 8 * n].view(b, n, 8)
    span = z_max - z_min
    q = torch.stack([uav[..., 0] * side, uav[..., 1] * side, z_min + uav[..., 2] * span], -1)
    mts = state[:, 8 * n : 8 * n + 3 * m].view(b, m, 3)
    p = torch.stack([mts[..., 0] * side, mts[..., 1] * side, torch.zeros_like(mts[..., 0])], -1)
    cover = state[:, 8 * n + 3 * m : 8 * n + 3 * m + n * m].view(b, n, m)
    valid = state[:, -m:] if dims.padded else None  # padded MTs stay out of the centroids
    # the environment's own decoding of the target (float64 there), not a copy of it
    geo = SimpleNamespace(area_side=side, z_min=z_min, z_max=z_max, r_u2m=reach, v_max=step, dt=1.0)
    layout = ActionLayout(n, m, flight=FLIGHT_ENCODINGS[int(flight)])
    raw = action[..., :3]
    target = flight_target(geo, layout, q, p, cover, raw, valid).to(state.dtype)  # type: ignore[arg-type]
    delta = target - q
    dist = delta.pow(2).sum(-1, keepdim=True).clamp_min(1e-12).sqrt()
    nxt = q + delta * (dist.clamp_max(step) / dist)
    rel = nxt.unsqueeze(-2) - p.unsqueeze(-3)  # (B, N, M, 3)
    d = rel.pow(2).sum(-1).clamp_min(1e-12).sqrt()
    norm = torch.stack([nxt[..., 0] / side, nxt[..., 1] / side, (nxt[..., 2] - z_min) / span], -1)
    dist, sine = d / reach, rel[..., 2] / d
    if valid is not None:  # 0 for the padding's MTs
        dist, sine = dist * valid[:, None, :], sine * valid[:, None, :]
    return torch.cat([norm.flatten(1), dist.flatten(1), sine.flatten(1)], -1)


def _softmax_last(x: torch.Tensor) -> torch.Tensor:
    """``torch.softmax(x, -1)`` written out (the same function up to round-off): on a
    CPU torch's kernel is several times slower for a last axis of N = 3 entries."""
    ex = (x - x.detach().amax(-1, keepdim=True)).exp()
    return ex / ex.sum(-1, keepdim=True)


def _softmax_last_(x: torch.Tensor) -> torch.Tensor:
    """:func:`_softmax_last` overwriting ``x`` (no gradient; the same values)."""
    x = x.sub_(x.amax(-1, keepdim=True)).exp_()
    return x.div_(x.sum(-1, keepdim=True))


def _uniform(like: torch.Tensor, gen: torch.Generator | None) -> torch.Tensor:
    u = torch.rand(like.shape, generator=gen, dtype=like.dtype, device=like.device)
    return u.clamp_(1e-6, 1 - 1e-6)


def _div(x: torch.Tensor, tau: float) -> torch.Tensor:
    """``x / tau``, skipping the (exact) division by 1 (the default temperature)."""
    return x if tau == 1.0 else x / tau


def layout_of(n_uav: int, n_mt: int, cfg: AlgoConfig) -> ActionLayout:
    """The environment's action decoding of an algorithm (flight encoding, share
    scale, local score and link prior from its config)."""
    return ActionLayout(
        n_uav,
        n_mt,
        share_scale=cfg.encoding.share_scale,
        flight=cfg.encoding.flight,
        local_score=cfg.encoding.local_score,
        link_prior=cfg.priors.link_prior,
        flight_reach=cfg.encoding.flight_reach,
        offload_scale=cfg.encoding.offload_scale,
    )


def keep_bias(cfg: AlgoConfig, n_uav: int, like: torch.Tensor) -> torch.Tensor:
    """``(N,)`` the offsets of the N migration options' logits: ``cfg.encoding.keep_bias`` on
    option 0 (keep), 0 on the others."""
    b = torch.zeros(n_uav, dtype=like.dtype, device=like.device)
    b[0] = cfg.encoding.keep_bias
    return b


#: the flight action ``flight_prior`` pulls towards by default: no offset from the
#: encoding's centroid, the lowest altitude (for ``"voronoi"``: the k-means hover
#: flight); ``PriorConfig.prior_altitude`` sets or drops the altitude entry
FLIGHT_PRIOR = (0.0, 0.0, -1.0)


def flight_prior_loss(cfg: AlgoConfig, pre: torch.Tensor) -> torch.Tensor:
    """``(B,)`` per transition, the mean over agents of ``Σ (tanh(u) - a0)²`` over the
    deterministic flight entries ``u = pre[..., :3]``, a0 = (0, 0,
    ``cfg.priors.prior_altitude``); with ``prior_altitude=None`` over the two horizontal
    entries only."""
    if cfg.priors.prior_altitude is None:
        return torch.tanh(pre[..., :2]).pow(2).sum(-1).mean(-1)
    a0 = torch.tensor((0.0, 0.0, cfg.priors.prior_altitude), dtype=pre.dtype, device=pre.device)
    return (torch.tanh(pre[..., :3]) - a0).pow(2).sum(-1).mean(-1)


def offload_prior_loss(dims: "Dims", pre: torch.Tensor) -> torch.Tensor:
    """``(B,)`` per transition, the mean over agents of ``Σ_m tanh(u_m)²`` over the
    deterministic offloading scores ``u = pre[..., 3 : 3 + M]`` (the residual of
    ``link_prior``'s best-link rule; 0 = k-means' offloading)."""
    return torch.tanh(pre[..., 3 : 3 + dims.n_mt]).pow(2).sum(-1).mean(-1)


def share_prior_loss(dims: "Dims", pre: torch.Tensor) -> torch.Tensor:
    """``(B,)`` per transition, the mean over agents of ``Σ tanh(u)²`` over the
    deterministic share logits ``u = pre[..., 3 + M + M N : act_dim]`` (0 = equal
    shares); 0 for an actor without share entries (``allocation`` set)."""
    start = 3 + dims.n_mt + dims.n_mt * dims.n_uav
    return torch.tanh(pre[..., start : dims.act_dim]).pow(2).sum(-1).mean(-1)


def warmup_actions(
    cfg: AlgoConfig, dims: "Dims", batch: int, gen: torch.Generator | None
) -> torch.Tensor:
    """``(batch, N, act_dim)`` random warm-up actions: uniform in [-1, 1], except that
    migration is a one-hot draw from the logits :func:`keep_bias` (so keep is
    favoured as the untrained actor favours it) and, with ``warmup_shares =
    "equal"``, the share logits are 0 (equal shares)."""
    n, m = dims.n_uav, dims.n_mt
    device = gen.device if gen is not None else None
    a = torch.rand((batch, n, dims.act_dim), generator=gen, device=device) * 2 - 1
    if cfg.encoding.keep_bias:
        u = torch.rand((batch, n, m, n), generator=gen, device=device).clamp_(1e-6, 1 - 1e-6)
        logits = keep_bias(cfg, n, u) - u.log().neg().log()
        p = F.one_hot(logits.argmax(-1), n).to(a.dtype)
        a[..., 3 + m : 3 + m + m * n] = (2 * p - 1).flatten(-2)
    if cfg.exploration.warmup_shares == "equal" and dims.act_dim > 3 + m + m * n:
        a[..., 3 + m + m * n :] = 0.0
    return a


def squash(
    cfg: AlgoConfig,
    dims: Dims,
    pre: torch.Tensor,
    mode: str,
    gen: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Actor pre-activations -> actions in [-1, 1] (and SAC's log-probability).

    Args:
        pre: ``(..., N, act_dim)`` (TD3/DDPG) or ``(..., N, 2 act_dim)`` (SAC).
        mode: ``"exec"`` deterministic (argmax migration, noise-free offload score);
            ``"explore"`` the behaviour policy (Gaussian noise on continuous
            entries, a gumbel-max sample of migration, a logistic-noise offload
            score); ``"train"`` the relaxed differentiable path (gumbel-softmax with
            temperature ``gumbel_tau``); ``"target"`` ``"train"`` plus TD3's clipped
            target smoothing noise.
        gen: the generator of every noise draw.

    Entries: flight and shares ``tanh``; offloading scores 2 σ(·) - 1 (a binary
    concrete relaxation of serve-vs-local); migration 2 p - 1 with p a (relaxed)
    one-hot over the N options. Returns ``(action, log_prob)`` where ``log_prob``
    ``(..., N)`` is only computed for SAC in modes other than ``"exec"``.
    """
    if mode not in ("exec", "explore", "train", "target"):
        raise ValueError(f"mode must be exec, explore, train or target, got {mode!r}")
    n, m, a_dim = dims.n_uav, dims.n_mt, dims.act_dim
    sl_off = slice(3, 3 + m)
    sl_mig = slice(3 + m, 3 + m + m * n)
    sac = cfg.update == "sac"
    # no gradient will be taken: intermediate results may be overwritten
    inplace = not (torch.is_grad_enabled() and pre.requires_grad)
    logp = None
    if sac:
        mean, log_std = pre[..., :a_dim], pre[..., a_dim:].clamp(LOG_STD_MIN, LOG_STD_MAX)
        if mode == "exec":
            u = mean
        else:
            eps = torch.randn(mean.shape, generator=gen, dtype=mean.dtype, device=mean.device)
            u = mean + log_std.exp() * eps
            gauss = -0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi)
            # tanh-squashed entries (all but migration) get the change of variables
            sq = torch.cat([u[..., : sl_mig.start], u[..., sl_mig.stop :]], dim=-1)
            corr = torch.log(1 - torch.tanh(sq) ** 2 + 1e-6).sum(-1)
            logp = gauss.sum(-1) - corr
        cont = torch.tanh(u)
        off = cont[..., sl_off]
    else:
        u = pre
        cont = torch.tanh(u)
        if mode in ("explore", "target"):
            std = cfg.exploration.explore_noise if mode == "explore" else cfg.learning.target_noise
            if std > 0:
                noise = torch.randn(cont.shape, generator=gen, dtype=u.dtype, device=u.device)
                noise = noise.mul_(std)
                if mode == "target":
                    noise = noise.clamp_(-cfg.learning.noise_clip, cfg.learning.noise_clip)
                # in place where no gradient reads tanh's result (the same values)
                cont = cont.add_(noise).clamp_(-1, 1) if inplace else (cont + noise).clamp(-1, 1)
        z = u[..., sl_off]
        if mode != "exec":
            # logistic noise log v - log(1 - v) = logit(v)
            noise = torch.logit(_uniform(z, gen))
            if mode == "explore" and cfg.exploration.discrete_noise != 1.0:
                noise = noise.mul_(cfg.exploration.discrete_noise)
            z = _div(z + noise, cfg.exploration.gumbel_tau)
        off = 2 * torch.sigmoid(z) - 1
    logits = u[..., sl_mig].unflatten(-1, (m, n))
    if cfg.encoding.keep_bias:
        logits = logits + keep_bias(cfg, n, logits)
    if mode == "exec":
        p = F.one_hot(logits.argmax(-1), n).to(logits.dtype)
    elif sac:
        p = (
            F.one_hot(logits.argmax(-1), n).to(logits.dtype)
            if mode == "explore"
            else _softmax_last(logits / cfg.exploration.gumbel_tau)
        )
    else:
        # gumbel noise -log(-log u)
        gumbel = _uniform(logits, gen).log_().neg_().log_().neg_()
        if mode == "explore" and cfg.exploration.discrete_noise != 1.0:
            gumbel = gumbel.mul_(cfg.exploration.discrete_noise)
        noisy = logits + gumbel
        if mode == "explore":
            p = F.one_hot(noisy.argmax(-1), n).to(logits.dtype)
        elif inplace:
            p = _softmax_last_(_div(noisy, cfg.exploration.gumbel_tau))
        else:
            p = _softmax_last(_div(noisy, cfg.exploration.gumbel_tau))
    if cfg.learning.straight_through and mode in ("train", "target"):
        # straight-through: the one-hot the environment executes forward (what the
        # buffer holds), the relaxed probabilities' gradient backward
        hard = F.one_hot(p.argmax(-1), n).to(p.dtype)
        p = hard if inplace else hard + (p - p.detach())
    mig = (p.mul_(2).sub_(1) if inplace else 2 * p - 1).flatten(-2)
    if inplace and not sac:
        # written into tanh's result (same values as the concatenation)
        cont[..., sl_off] = off
        cont[..., sl_mig] = mig
        return cont, logp
    parts = [cont[..., :3], off, mig]
    if a_dim > sl_mig.stop:
        parts.append(cont[..., sl_mig.stop :])
    return torch.cat(parts, dim=-1), logp


def bc_loss(
    cfg: AlgoConfig, dims: Dims, pre: torch.Tensor, target: torch.Tensor, weight: torch.Tensor
) -> torch.Tensor:
    """Behaviour cloning of demonstrated actions ``target (B, N, act_dim)`` by the
    deterministic actor of pre-activations ``pre`` (SAC: its mean), averaged over
    the rows with ``weight (B,)`` = 1 (0 where a transition is no demonstration).

    Flight and share entries: squared error of ``tanh``; offloading scores ``2 σ(z) -
    1``: binary cross-entropy of ``σ(z)`` against ``(score + 1)/2``; migration:
    cross-entropy of the option logits (keep bias included) against the demonstrated
    option. Per agent, summed over entries (the offloading and migration terms are
    0 at their minimum only for hard targets).
    """
    n, m, a_dim = dims.n_uav, dims.n_mt, dims.act_dim
    sl_off = slice(3, 3 + m)
    sl_mig = slice(3 + m, 3 + m + m * n)
    u = pre[..., :a_dim]
    err = (torch.tanh(u[..., :3]) - target[..., :3]).pow(2).sum(-1)
    # offloading scores 2 σ(z) - 1: cross-entropy of σ(z) against (score + 1) / 2
    p_off = (target[..., sl_off] + 1) / 2
    err = err + F.binary_cross_entropy_with_logits(u[..., sl_off], p_off, reduction="none").sum(-1)
    if a_dim > sl_mig.stop:
        rest = torch.tanh(u[..., sl_mig.stop :]) - target[..., sl_mig.stop :]
        err = err + rest.pow(2).sum(-1)
    logits = u[..., sl_mig].unflatten(-1, (m, n))
    if cfg.encoding.keep_bias:
        logits = logits + keep_bias(cfg, n, logits)
    option = target[..., sl_mig].unflatten(-1, (m, n)).argmax(-1)
    ce = F.cross_entropy(logits.flatten(0, -2), option.flatten(), reduction="none")
    err = err + ce.view(option.shape).sum(-1)  # (B, N)
    w = weight.to(err.dtype)
    return (err.mean(-1) * w).sum() / w.sum().clamp_min(1.0)
