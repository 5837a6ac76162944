"""Per-agent observations, the global state and the heterogeneous graph of a slot.

Everything is built from the state and its :class:`uavopt.Channel`; numpy or torch,
any batch shape. Features are normalised to O(1):

- positions: x/L, y/L, (z - z_min)/(z_max - z_min); relative positions divided by the
  link range (R_U2U between UAVs, R_U2M from a UAV to an MT);
- velocity / v_max; battery / E_batt; CPU f_n / :data:`CPU_REF`;
- task size / task_bits_max; channel gain as (10 log10 h - :data:`GAIN_REF_DB`) / 20;
  LoS probability as is.

**Observation of UAV n** (flat, :func:`obs_dim` = 8 + 4 (N-1) + 7 M entries):

=============  =====================  ==============================================
block          size                   entries
=============  =====================  ==============================================
self           8                      x, y, z, vx, vy, vz, battery, cpu
neighbours     (N-1) × 4              mask, dx, dy, dz of each other UAV (index
                                      order, skipping n); zero unless within R_U2U
MTs            M × 7                  mask, dx, dy, dz, task size, gain, P_LoS of
                                      each MT (index order); zero unless within R_U2M
                                      (``all_mts``: filled for every MT)
=============  =====================  ==============================================

**Global state** (:func:`state_dim` = 8 N + 3 M + 2 N M + N² entries): every UAV's
self block, every MT's (x, y, task size), the coverage mask and normalised gain of
every (UAV, MT) pair, and the UAV-UAV link mask.

**Heterogeneous graph** (:class:`HeteroGraph`, padded to ``m_max`` MTs with masks):
node features of the two types, the adjacency of the meta-paths UAV-UAV (N_n) and
MT-UAV (M_n) of SPEC §3, and edge features (relative position, LoS probability, gain).
"""

import itertools
from typing import Any, NamedTuple

import numpy as np

from .. import backend as bk
from ..channel import Channel
from ..scenario import Scenario
from ..types import State
from .actions import migration_targets

__all__ = [
    "CPU_REF",
    "EDGE_FEATURES",
    "GAIN_REF_DB",
    "MT_FEATURES",
    "OBS_MT_FEATURES",
    "OBS_NEIGHBOUR_FEATURES",
    "UAV_FEATURES",
    "HeteroGraph",
    "build_graph",
    "global_state",
    "graph_spec",
    "obs_dim",
    "observe",
    "pad_obs",
    "pad_state",
    "padded_state_dim",
    "state_dim",
]

#: CPU frequency [cycles/s] that normalises f_n.
CPU_REF = 1e10
#: Gain [dB] that centres the normalised channel gain (A2G gains here span about
#: -85 to -125 dB).
GAIN_REF_DB = -100.0
UAV_FEATURES = ("x", "y", "z", "vx", "vy", "vz", "battery", "cpu")
MT_FEATURES = ("x", "y", "task")
EDGE_FEATURES = ("dx", "dy", "dz", "p_los", "gain")
#: The entries of each other UAV's block in an agent's observation (index order).
OBS_NEIGHBOUR_FEATURES = ("mask", "dx", "dy", "dz")
#: The entries of each MT's block in an agent's observation (index order).
OBS_MT_FEATURES = ("mask", "dx", "dy", "dz", "task", "gain", "p_los")


def obs_dim(sc: Scenario) -> int:
    """Length of one agent's observation: 8 + 4 (N-1) + 7 M."""
    return (
        len(UAV_FEATURES)
        + len(OBS_NEIGHBOUR_FEATURES) * (sc.n_uav - 1)
        + len(OBS_MT_FEATURES) * sc.n_mt
    )


def state_dim(sc: Scenario) -> int:
    """Length of the global state: 8 N + 3 M + 2 N M + N²."""
    n, m = sc.n_uav, sc.n_mt
    return len(UAV_FEATURES) * n + 3 * m + 2 * n * m + n * n


def _gain_feature(gain: Any) -> Any:
    """(10 log10 h - GAIN_REF_DB) / 20 with h limited to [1e-30, 1] (so in [-10, 5]):
    two UAVs clipped onto the same corner have an infinite A2A gain, and a
    feature must stay finite."""
    xp = bk.namespace(gain)
    db = 10.0 * xp.log10(xp.clip(gain, 1e-30, 1.0))
    return (db - GAIN_REF_DB) / 20.0


def uav_features(sc: Scenario, state: State, velocity: Any) -> Any:
    """``(..., N, 8)`` UAV node features / self blocks (see the module doc)."""
    q = state.uav_pos
    xp = bk.namespace(q)
    v = bk.asfloat(velocity, q)
    battery = bk.asfloat(state.battery, q) / sc.e_batt
    cpu = xp.zeros_like(battery) + sc.f_uav / CPU_REF
    cols = [
        q[..., 0] / sc.area_side,
        q[..., 1] / sc.area_side,
        (q[..., 2] - sc.z_min) / (sc.z_max - sc.z_min),
        v[..., 0] / sc.v_max,
        v[..., 1] / sc.v_max,
        v[..., 2] / sc.v_max,
        battery,
        cpu,
    ]
    return xp.stack(cols, axis=-1)


def mt_features(sc: Scenario, state: State) -> Any:
    """``(..., M, 3)`` MT node features: x/L, y/L, task size / task_bits_max."""
    p = state.mt_pos
    xp = bk.namespace(p)
    u = bk.asfloat(state.task_bits, p) / sc.task_bits_max
    return xp.stack([p[..., 0] / sc.area_side, p[..., 1] / sc.area_side, u], axis=-1)


def observe(
    sc: Scenario, state: State, channel: Channel, velocity: Any, all_mts: bool = False
) -> Any:
    """Per-agent observations ``(..., N, obs_dim)`` (layout in the module doc).

    Args:
        state: the slot's state; ``channel``: its :func:`uavopt.channel_state`.
        velocity: ``(..., N, 3)`` [m/s] each UAV's velocity over the last slot.
        all_mts: fill every MT's block, also those beyond R_U2M (the mask still says
            which the UAV covers); default False, the paper's local observation.
    """
    q, p = state.uav_pos, state.mt_pos
    xp = bk.namespace(q)
    n, m = sc.n_uav, sc.n_mt
    batch = tuple(q.shape[:-2])
    own = uav_features(sc, state, velocity)  # (..., N, 8)

    # neighbours: relative positions of the other UAVs, masked by N_n
    # the other UAVs of each UAV in index order: the migration options without "keep"
    others = bk.asarray(migration_targets(n)[:, 1:], q) if n > 1 else None
    blocks = [own]
    if n > 1:
        rel = (q[..., None, :, :] - q[..., :, None, :]) / sc.r_u2u  # (..., N, N, 3): k - n
        rows = bk.arange(n, others)[:, None]
        rel_o = rel[..., rows, others, :]  # (..., N, N-1, 3)
        mask_o = bk.asfloat(channel.links[..., rows, others], q)  # (..., N, N-1)
        nb = xp.concatenate([mask_o[..., None], rel_o * mask_o[..., None]], axis=-1)
        blocks.append(nb.reshape(*batch, n, 4 * (n - 1)))

    # MTs: relative position, task size, gain and LoS probability, masked by M_n
    cover = bk.asfloat(channel.cover, q)  # (..., N, M)
    rel_m = (p[..., None, :, :] - q[..., :, None, :]) / sc.r_u2m  # (..., N, M, 3)
    u = bk.asfloat(state.task_bits, q)[..., None, :] / sc.task_bits_max
    feats = xp.concatenate(
        [
            cover[..., None],
            rel_m,
            xp.broadcast_to(u, cover.shape)[..., None],
            _gain_feature(channel.gain)[..., None],
            channel.plos[..., None],
        ],
        axis=-1,
    )
    if not all_mts:
        feats = feats * cover[..., None]
    blocks.append(feats.reshape(*batch, n, 7 * m))
    return xp.concatenate(blocks, axis=-1)


def global_state(sc: Scenario, state: State, channel: Channel, velocity: Any) -> Any:
    """The global state ``(..., state_dim)`` for centralised critics."""
    q = state.uav_pos
    xp = bk.namespace(q)
    batch = tuple(q.shape[:-2])
    cover = bk.asfloat(channel.cover, q)
    parts = [
        uav_features(sc, state, velocity).reshape(*batch, -1),
        mt_features(sc, state).reshape(*batch, -1),
        cover.reshape(*batch, -1),
        (_gain_feature(channel.gain) * cover).reshape(*batch, -1),
        bk.asfloat(channel.links, q).reshape(*batch, -1),
    ]
    return xp.concatenate(parts, axis=-1)


def padded_state_dim(n_uav: int, m_max: int) -> int:
    """Length of a :func:`pad_state` state: 8 N + 3 M_max + 2 N M_max + N² + M_max."""
    return len(UAV_FEATURES) * n_uav + 3 * m_max + 2 * n_uav * m_max + n_uav**2 + m_max


def pad_obs(obs: Any, n_mt: int, m_max: int) -> Any:
    """Observations ``(..., N, obs_dim(M))`` -> ``(..., N, obs_dim(M_max))``: the
    missing MTs' blocks appended as zeros, which is what an MT outside R_U2M looks
    like (its mask 0), so an actor reads them as MTs it does not cover."""
    if m_max < n_mt:
        raise ValueError(f"m_max={m_max} is smaller than the scenario's n_mt={n_mt}")
    return bk.pad_last(obs, obs.shape[-1] + len(OBS_MT_FEATURES) * (m_max - n_mt))


def pad_state(state: Any, n_uav: int, n_mt: int, m_max: int) -> Any:
    """Global states ``(..., state_dim(N, M))`` -> ``(..., padded_state_dim(N,
    M_max))``: each per-MT block (MT features, coverage, gain) padded with zeros to
    M_max MTs, then the MT validity ``(M_max,)`` (1 for the M real MTs, 0 for the
    padding) appended, so a critic and the afterstate features can tell padding
    from an uncovered MT."""
    n, m, u = n_uav, n_mt, len(UAV_FEATURES)
    if m_max < m:
        raise ValueError(f"m_max={m_max} is smaller than the scenario's n_mt={m}")
    xp = bk.namespace(state)
    batch = tuple(state.shape[:-1])
    cuts = [u * n, 3 * m, n * m, n * m, n * n]
    edges = np.cumsum([0, *cuts])
    if state.shape[-1] != edges[-1]:
        raise ValueError(f"a state of N={n}, M={m} has {edges[-1]} entries, got {state.shape[-1]}")
    part = [state[..., a:b] for a, b in itertools.pairwise(edges)]
    valid = bk.asfloat(np.arange(m_max) < m, state)
    valid = xp.broadcast_to(valid, (*batch, m_max)) if batch else valid
    blocks = [
        part[0],
        bk.pad_last(part[1], 3 * m_max),
        bk.pad_last(part[2].reshape(*batch, n, m), m_max).reshape(*batch, n * m_max),
        bk.pad_last(part[3].reshape(*batch, n, m), m_max).reshape(*batch, n * m_max),
        part[4],
        valid,
    ]
    return xp.concatenate(blocks, axis=-1)


class HeteroGraph(NamedTuple):
    """The heterogeneous graph of a slot, padded dense tensors (batch ``...``).

    Attributes:
        uav_x: ``(..., N, 8)`` UAV node features (:data:`UAV_FEATURES`).
        mt_x: ``(..., M_max, 3)`` MT node features (:data:`MT_FEATURES`), 0 if padded.
        mt_mask: ``(..., M_max)`` bool, true for real MTs.
        adj_uu: ``(..., N, N)`` bool, UAV-UAV meta-path: n' ∈ N_n (no self loops).
        adj_mu: ``(..., N, M_max)`` bool, MT-UAV meta-path: m ∈ M_n.
        edge_uu: ``(..., N, N, 5)`` (:data:`EDGE_FEATURES`) of the link n -> n':
            (q_n' - q_n)/R_U2U, P_LoS = 1 (A2A is LoS), normalised A2A gain.
        edge_mu: ``(..., N, M_max, 5)`` of the link n <- m: (q_m - q_n)/R_U2M,
            P_LoS, normalised A2G gain. Edge features are 0 where there is no edge.
    """

    uav_x: Any
    mt_x: Any
    mt_mask: Any
    adj_uu: Any
    adj_mu: Any
    edge_uu: Any
    edge_mu: Any

    def to(self, device: Any = None) -> "HeteroGraph":
        """Every tensor on a backend (``None`` numpy, else a torch device)."""
        return HeteroGraph(*(bk.to_backend(x, device) for x in self))


def graph_spec(n_uav: int, n_mt: int) -> dict[str, tuple[tuple[int, ...], str]]:
    """The shape of each :class:`HeteroGraph` field for one sample (no batch axes)
    and its kind, ``"float"`` or ``"bool"``, in field order: what a learner's replay
    buffer and encoder are sized from (``n_mt`` is M_max where the graph is padded)."""
    u, m, e = len(UAV_FEATURES), len(MT_FEATURES), len(EDGE_FEATURES)
    return {
        "uav_x": ((n_uav, u), "float"),
        "mt_x": ((n_mt, m), "float"),
        "mt_mask": ((n_mt,), "bool"),
        "adj_uu": ((n_uav, n_uav), "bool"),
        "adj_mu": ((n_uav, n_mt), "bool"),
        "edge_uu": ((n_uav, n_uav, e), "float"),
        "edge_mu": ((n_uav, n_mt, e), "float"),
    }


def build_graph(
    sc: Scenario, state: State, channel: Channel, velocity: Any, m_max: int | None = None
) -> HeteroGraph:
    """The slot's :class:`HeteroGraph`, with the MT axis padded to ``m_max`` (default M).

    Raises:
        ValueError: ``m_max`` smaller than the scenario's M.
    """
    m_max = sc.n_mt if m_max is None else int(m_max)
    if m_max < sc.n_mt:
        raise ValueError(f"m_max={m_max} is smaller than the scenario's n_mt={sc.n_mt}")
    q, p = state.uav_pos, state.mt_pos
    xp = bk.namespace(q)
    pad = m_max - sc.n_mt
    links = channel.links
    cover = channel.cover
    e_uu = (
        xp.concatenate(
            [
                (q[..., None, :, :] - q[..., :, None, :]) / sc.r_u2u,
                xp.ones_like(channel.gain_a2a)[..., None],
                _gain_feature(channel.gain_a2a)[..., None],
            ],
            axis=-1,
        )
        * bk.asfloat(links, q)[..., None]
    )
    e_mu = (
        xp.concatenate(
            [
                (p[..., None, :, :] - q[..., :, None, :]) / sc.r_u2m,
                channel.plos[..., None],
                _gain_feature(channel.gain)[..., None],
            ],
            axis=-1,
        )
        * bk.asfloat(cover, q)[..., None]
    )
    mt_x = mt_features(sc, state)
    mt_mask = xp.ones_like(mt_x[..., 0]) > 0
    if pad:
        batch = tuple(q.shape[:-2])
        n = sc.n_uav

        def padded(x: Any, axis: int, shape: tuple[int, ...]) -> Any:
            zeros = xp.zeros_like(x[..., :1] if axis == -1 else x[..., :1, :])
            zeros = xp.broadcast_to(zeros, shape)
            return xp.concatenate([x, zeros], axis=axis)

        mt_x = padded(mt_x, -2, (*batch, pad, 3))
        mt_mask = padded(mt_mask, -1, (*batch, pad))
        cover = padded(cover, -1, (*batch, n, pad))
        e_mu = padded(e_mu, -2, (*batch, n, pad, len(EDGE_FEATURES)))
    return HeteroGraph(
        uav_x=uav_features(sc, state, velocity),
        mt_x=mt_x,
        mt_mask=mt_mask,
        adj_uu=links,
        adj_mu=cover,
        edge_uu=e_uu,
        edge_mu=e_mu,
    )
