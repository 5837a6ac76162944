"""The action encoding of a UAV agent, executed (argmax) and relaxed (torch).

Each UAV agent ``n`` emits one flat vector ``a_n`` of :func:`action_dim` entries in
[-1, 1] (a tanh actor's output). Its layout (:class:`ActionLayout`), with ``M`` MT
slots in MT index order and ``N`` UAVs:

============  ==========  ==============================================================
slice         size        meaning
============  ==========  ==============================================================
flight        3           a target point (``"waypoint"``, the default) or speed,
                          heading, pitch (``"velocity"``, the paper's); see below
offload       M           score of this UAV for serving each MT
migrate       M · N       per MT, logits over {keep, the other N-1 UAVs in index order}
bw            M           uplink-share logits of the MTs this UAV serves
bw_mig        M           A2A-share logits of the tasks this UAV migrates out
cpu           M           CPU-share logits of the tasks this UAV executes
============  ==========  ==============================================================

Decoding (:func:`decode_actions`) can only produce decisions that meet every
constraint of SPEC §2 and §6:

- flight ``"waypoint"`` (:attr:`ActionLayout.flight`, the default): a target point
  in the box, ``x* = (a0 + 1)/2 L``, ``y* = (a1 + 1)/2 L``,
  ``z* = z_min + (a2 + 1)/2 (z_max - z_min)``; the UAV flies straight towards it at
  ``min(v_max, distance / dt)`` and stops on it, so a constant action hovers at one
  point (a relative target would drift with any bias of the actor). The target is
  a point of the box and the move a piece of the segment to it, so the decoded
  flight never leaves the box (the box is convex). No heading wraps.
- flight ``"centroid"``: a target relative to what the agent observes, the centroid
  of the MTs it covers (its own (x, y) if none) + (a0, a1) R_U2M, clipped to the
  area; altitude as for ``"waypoint"``. a = 0 flies to the covered MTs.
- flight ``"voronoi"``: a target relative to the centroid of the MTs nearer (in
  the plane) to this UAV than to any other, its own (x, y) if none, + (a0, a1)
  R_U2M, clipped to the area; altitude as for ``"waypoint"``. Flying to it is one
  Lloyd step of k-means from the UAVs' positions, so a = (0, 0, -1) in every slot
  is the k-means hover heuristic's flight; the MT-to-UAV split needs every UAV's
  position (the global state; the U2U links share them). The covered-MT centroid
  of ``"centroid"`` instead sends UAVs that cover the same MTs to the same point.
- flight ``"kmeans"``: as ``"voronoi"``, relative to the UAV's centroid of Lloyd's
  k-means run to convergence (20 iterations) from the UAVs' positions, the
  k-means hover heuristic's own target: a = (0, 0, -1) in every slot is that
  heuristic's flight (one Lloyd step per slot, ``"voronoi"``, can settle in
  another clustering: 35.0 against 36.2 on seeds 0-4, docs/history.md).
  The three offset encodings scale (a0, a1) by :attr:`ActionLayout.flight_reach`
  (1 by default: offsets up to R_U2M).
- flight ``"displacement"``: a target relative to the UAV itself, its position +
  (a0, a1, a2) v_max dt, clipped into the box and flown to as ``"waypoint"``: a = 0
  hovers in place (no heuristic's decision; a zero-output actor keeps the UAVs
  where the episode placed them), one slot's move at most v_max dt (√3 v_max dt
  targets along a diagonal are flown to at v_max).
- flight ``"velocity"`` (the paper's encoding, kept as a named option): speed =
  v_max (a + 1)/2 ∈ [0, v_max]; heading = π a (π itself maps to -π); sin(pitch) = a
  scaled into the range that keeps the altitude in [z_min, z_max] after the move
  (a = 0 level, ±1 the steepest climb or descent allowed). It keeps the altitude
  but not the horizontal box, and a = 0 flies at v_max/2.
- each MT goes to the covering UAV with the highest score, or stays local when no
  covering UAV's score beats :attr:`ActionLayout.local_score` (0). With
  :attr:`ActionLayout.link_prior` β > 0 a UAV's score is its action plus
  ``β · clip((SINR_dB - best SINR_dB) / LINK_SPAN_DB, -1, 0)``, the MT's best
  covering link (SPEC §4) scoring no bias: a = 0 offloads every MT to its
  best-SINR UAV (the k-means heuristic's offloading), and the action is a
  residual around it (:func:`link_bias`);
- a served task follows its serving UAV's migration logits, over keep and the linked
  neighbours only;
- shares are softmaxes (logits times :attr:`ActionLayout.share_scale`) over the tasks
  a UAV serves (uplink), migrates (A2A) and executes (CPU), times the pool.

The relaxed path (:func:`relaxed_actions`, torch) replaces every argmax by a
gumbel-softmax with temperature ``tau`` and every share by its expectation under
those probabilities, so gradients reach every action component; the learners train
through it and execute the argmax path.

About 680 lines: the decoding, its differentiable relaxation and its inverse
(:func:`encode_decision`) must agree entry by entry, so they live together.
"""

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .. import backend as bk
from ..channel import Channel
from ..mobility import clip_to_box, fly, pitch_in_range
from ..policies import kmeans_centroids, nearest_centre, weighted_centres
from ..scenario import Scenario
from ..semantic import abg_similarity
from ..types import Decision, Flight, State

__all__ = [
    "FLIGHT_ENCODINGS",
    "ActionError",
    "ActionLayout",
    "RelaxedDecision",
    "action_dim",
    "decode_actions",
    "encode_decision",
    "flight_of",
    "link_bias",
    "migration_targets",
    "pad_actions",
    "relaxed_actions",
    "slice_actions",
    "waypoint_target",
]


#: The flight encodings of :attr:`ActionLayout.flight`.
FLIGHT_ENCODINGS = ("waypoint", "centroid", "velocity", "voronoi", "kmeans", "displacement")
#: the flight encodings whose target is an offset from a centroid
OFFSET_FLIGHTS = ("centroid", "voronoi", "kmeans")

#: [dB] the SINR shortfall below an MT's best covering link at which
#: :func:`link_bias` reaches its full -β (MTs covered twice on k-means' flight have
#: links 7.5-11.7 dB apart, 10th-90th percentile; docs/history.md)
LINK_SPAN_DB = 10.0


class ActionError(ValueError):
    """Raw actions of the wrong shape or outside [-1, 1]."""


@dataclass(frozen=True)
class ActionLayout:
    """Slices of one agent's action vector and the decoding constants.

    Attributes:
        n_uav, n_mt: N and M of the scenario.
        local_score: the score an MT's local option has; a UAV must beat it (in
            [-1, 1), the range of the scores; 0 by default: a score's sign says
            serve or not).
        share_scale: logits are multiplied by this before a softmax (a tanh output
            in [-1, 1] then spans share ratios up to e^(2·scale)).
        offload_scale: scores are multiplied by this in the relaxed softmax.
        flight: ``"waypoint"`` (a target point in the box, flown to; the default),
            ``"centroid"`` (a target relative to the centroid of the covered MTs),
            ``"voronoi"`` (relative to the centroid of the MTs nearest to the UAV),
            ``"kmeans"`` (relative to the UAV's k-means centroid), ``"displacement"``
            (relative to the UAV itself, one slot's reach: zero hovers) or
            ``"velocity"`` (the paper's speed, heading, pitch).
        link_prior: β of :func:`link_bias`, added to the offloading scores (0: none);
            in [0, 1 - local_score), so that a score of 1 on any covering UAV
            still beats -1 on the others and the local option (every decision
            stays representable, :func:`encode_decision`).
        flight_reach: the offset encodings' (``"centroid"``, ``"voronoi"``,
            ``"kmeans"``) horizontal range as a fraction of R_U2M, in (0, 1]: a raw
            (a0, a1) moves the target by (a0, a1) · flight_reach · R_U2M from the
            encoding's centroid (1: up to R_U2M, the default). Smaller values make
            the flight a local correction of the centroid: a raw action of the
            same size, a critic's step or an exploration draw, moves the UAV less.
            Ignored by ``"waypoint"`` and ``"velocity"`` (1 required there).
    """

    n_uav: int
    n_mt: int
    local_score: float = 0.0
    share_scale: float = 4.0
    offload_scale: float = 4.0
    flight: str = "waypoint"
    link_prior: float = 0.0
    flight_reach: float = 1.0

    def __post_init__(self) -> None:
        if self.flight not in FLIGHT_ENCODINGS:
            raise ValueError(f"flight must be one of {FLIGHT_ENCODINGS}, got {self.flight!r}")
        if not 0.0 < self.flight_reach <= 1.0:
            raise ValueError(f"flight_reach must lie in (0, 1], got {self.flight_reach!r}")
        if self.flight_reach != 1.0 and self.flight not in OFFSET_FLIGHTS:
            raise ValueError(
                f"flight_reach scales the offset encodings {OFFSET_FLIGHTS}; the flight "
                f"{self.flight!r} needs flight_reach = 1, got {self.flight_reach!r}"
            )
        if not -1.0 <= self.local_score < 1.0:
            raise ValueError(
                f"local_score must lie in [-1, 1) (scores do), got {self.local_score!r}"
            )
        if not 0.0 <= self.link_prior < 1.0 - self.local_score:
            raise ValueError(
                f"link_prior must lie in [0, 1 - local_score) = [0, {1.0 - self.local_score:g}) "
                f"(so that every decision stays representable), got {self.link_prior!r}"
            )

    @property
    def dim(self) -> int:
        return 3 + self.n_mt * (4 + self.n_uav)

    @property
    def slices(self) -> dict[str, slice]:
        m, n = self.n_mt, self.n_uav
        edges = {"flight": 3, "offload": m, "migrate": m * n, "bw": m, "bw_mig": m, "cpu": m}
        out, start = {}, 0
        for name, size in edges.items():
            out[name] = slice(start, start + size)
            start += size
        return out


def slice_actions(layout: ActionLayout, actions: Any, n_mt: int) -> tuple[ActionLayout, Any]:
    """Raw actions ``(..., N, layout.dim)`` of a layout padded to ``layout.n_mt`` MTs
    -> the layout of the first ``n_mt`` MTs and its actions ``(..., N, dim(n_mt))``:
    each per-MT block (offloading, migration, the three shares) cut to its first
    ``n_mt`` MTs (the rest, the padding's entries, dropped).

    ``actions=None`` returns the smaller layout alone (``(layout, None)``).

    Raises:
        ValueError: ``n_mt`` larger than the layout's.
    """
    if actions is not None and actions.shape[-1] != layout.dim:
        raise ActionError(
            f"actions have width {actions.shape[-1]}, expected {layout.dim}: the layout "
            f"padded to M_max={layout.n_mt} MTs (3 + M_max (4 + N)), whatever the drawn M"
        )
    if n_mt == layout.n_mt:
        return layout, actions
    if not 1 <= n_mt <= layout.n_mt:
        raise ValueError(f"n_mt={n_mt} must lie in 1..{layout.n_mt} (the padded layout's M)")
    small = dataclasses.replace(layout, n_mt=n_mt)
    if actions is None:
        return small, None
    xp = bk.namespace(actions)
    n = layout.n_uav
    parts = []
    for name, sl in layout.slices.items():
        block = actions[..., sl]
        if name == "migrate":  # (M, N) options per MT, MT-major
            block = block.reshape(*block.shape[:-1], layout.n_mt, n)[..., :n_mt, :]
            block = block.reshape(*block.shape[:-2], n_mt * n)
        elif name != "flight":
            block = block[..., :n_mt]
        parts.append(block)
    return small, xp.concatenate(parts, axis=-1)


def pad_actions(layout: ActionLayout, actions: Any, m_max: int) -> Any:
    """The inverse of :func:`slice_actions`: actions ``(..., N, layout.dim)`` ->
    ``(..., N, dim(m_max))`` of the layout padded to ``m_max`` MTs, the padding's
    entries 0."""
    if actions.shape[-1] != layout.dim:
        raise ActionError(f"actions have width {actions.shape[-1]}, expected {layout.dim}")
    if m_max == layout.n_mt:
        return actions
    if m_max < layout.n_mt:
        raise ValueError(f"m_max={m_max} is smaller than the layout's n_mt={layout.n_mt}")
    xp = bk.namespace(actions)
    n = layout.n_uav
    parts = []
    for name, sl in layout.slices.items():
        block = actions[..., sl]
        if name == "migrate":  # (M, N) MT-major: pad the MT axis
            block = bk.pad_last(block, m_max * n)
        elif name != "flight":
            block = bk.pad_last(block, m_max)
        parts.append(block)
    return xp.concatenate(parts, axis=-1)


def action_dim(sc: Scenario) -> int:
    """Length of one agent's action vector: 3 + M (4 + N)."""
    return ActionLayout(sc.n_uav, sc.n_mt).dim


def migration_targets(n_uav: int) -> np.ndarray:
    """``(N, N)`` int: the UAV that option ``j`` of source ``n`` sends a task to
    (option 0 = keep = ``n`` itself, then the other UAVs in index order)."""
    j = np.arange(n_uav)
    n = np.arange(n_uav)[:, None]
    return np.where(j == 0, n, np.where(j - 1 < n, j - 1, j))


def _migration_options(links: Any) -> tuple[Any, Any]:
    """``targets (N, N)``: the UAV of option j of source n (:func:`migration_targets`),
    and ``allowed (..., N, N)``: option j of n is keep or a link n -> targets[n, j]."""
    n = links.shape[-1]
    targets = bk.asarray(migration_targets(n), links)
    allowed = links[..., bk.arange(n, links)[:, None], targets]
    return targets, allowed | (bk.arange(n, links) == 0)


def _split(layout: ActionLayout, a: Any) -> dict[str, Any]:
    m, n = layout.n_mt, layout.n_uav
    parts = {k: a[..., s] for k, s in layout.slices.items()}
    parts["migrate"] = parts["migrate"].reshape(*a.shape[:-1], m, n)
    return parts


def _check(layout: ActionLayout, actions: Any, batch: tuple[int, ...]) -> None:
    want = (*batch, layout.n_uav, layout.dim)
    if tuple(actions.shape) != want:
        raise ActionError(
            f"actions have shape {tuple(actions.shape)}, expected {want} "
            f"(batch, n_uav, action_dim = 3 + M·(4 + N))"
        )
    if not bk.all_finite(actions):
        raise ActionError("actions hold non-finite values")
    lo, hi = float(actions.min()), float(actions.max())
    if lo < -1.0 or hi > 1.0:
        where = np.argwhere(np.abs(bk.to_numpy(actions)) > 1.0)[0]
        agent, comp = int(where[-2]), int(where[-1])
        name = next(k for k, s in layout.slices.items() if s.start <= comp < s.stop)
        raise ActionError(
            f"actions must lie in [-1, 1], got values in [{lo:.4g}, {hi:.4g}] "
            f"(first at batch entry {tuple(int(i) for i in where[:-2])}, agent uav_{agent}, "
            f"component {comp} of '{name}')"
        )


def _flight(sc: Scenario, uav_z: Any, raw: Any) -> Flight:
    """Speed, heading, pitch from raw flight actions ``(..., N, 3)`` in [-1, 1].

    sin(pitch) = a · hi for a ≥ 0 and a · |lo| for a < 0, where [lo, hi] ⊆ [-1, 1] is
    the range of sin θV that keeps the altitude in [z_min, z_max] at this speed: a = 0
    is level flight, ±1 the steepest climb or descent allowed (and the map has a
    gradient everywhere inside).
    """
    xp = bk.namespace(raw)
    speed = sc.v_max * 0.5 * (raw[..., 0] + 1.0)
    heading = np.pi * raw[..., 1]
    heading = xp.where(heading >= np.pi, -np.pi, heading)
    return Flight(speed, heading, pitch_in_range(sc, uav_z, speed, raw[..., 2]))


def waypoint_target(sc: Scenario, raw: Any) -> Any:
    """``(..., N, 3)`` [m] target points of raw waypoint actions ``(..., N, 3)`` in
    [-1, 1]: each entry mapped linearly onto [0, L], [0, L], [z_min, z_max]. A move
    that ends on a wall is inside the box up to the kinematics' rounding, which the
    box check tolerates (:data:`uavopt.mobility.POSITION_TOL`)."""
    xp = bk.namespace(raw)
    half = 0.5 * (raw + 1.0)
    x = half[..., 0] * sc.area_side
    y = half[..., 1] * sc.area_side
    return xp.stack([x, y, _altitude(sc, raw[..., 2])], axis=-1)


def displacement_target(sc: Scenario, uav_pos: Any, raw: Any) -> Any:
    """``(..., N, 3)`` [m] the target points of raw ``"displacement"`` actions: the
    UAV's position plus ``raw · v_max dt`` (each axis), clipped into the box; a = 0
    hovers where the UAV is."""
    return clip_to_box(sc, uav_pos + raw * (sc.v_max * sc.dt))


def _altitude(sc: Scenario, a: Any) -> Any:
    """[m] the target altitude of a raw waypoint or centroid entry ``a`` in [-1, 1]."""
    return sc.z_min + 0.5 * (a + 1.0) * (sc.z_max - sc.z_min)


def centroid_target(sc: Scenario, uav_pos: Any, mt_pos: Any, cover: Any, raw: Any) -> Any:
    """``(..., N, 3)`` [m] targets of raw ``"centroid"`` flight actions: the centroid
    of the MTs the UAV covers (its own (x, y) when it covers none) + a R_U2M,
    clipped to the area; the altitude as for ``"waypoint"``."""
    return _offset_target(sc, uav_pos, mt_pos, bk.asfloat(cover, raw), raw)


def voronoi_weights(uav_pos: Any, mt_pos: Any) -> Any:
    """``(..., N, M)`` 1.0 where UAV n is the nearest UAV to MT m in the plane (the
    first such UAV on ties), else 0.0: the k-means assignment step
    (:func:`uavopt.policies.nearest_centre`)."""
    return nearest_centre(uav_pos, mt_pos)


def voronoi_target(sc: Scenario, uav_pos: Any, mt_pos: Any, raw: Any, valid: Any = None) -> Any:
    """``(..., N, 3)`` [m] targets of raw ``"voronoi"`` flight actions: the centroid
    of the MTs nearest to the UAV (:func:`voronoi_weights`; its own (x, y) when
    none) + a R_U2M, clipped to the area; the altitude as for ``"waypoint"``.
    ``valid (..., M)``: 0 for padded MTs, which are left out (default none)."""
    w = bk.asfloat(voronoi_weights(uav_pos, mt_pos), raw)
    if valid is not None:
        w = w * bk.asfloat(valid, raw)[..., None, :]
    return _offset_target(sc, uav_pos, mt_pos, w, raw)


def kmeans_target(sc: Scenario, uav_pos: Any, mt_pos: Any, raw: Any, valid: Any = None) -> Any:
    """``(..., N, 3)`` [m] targets of raw ``"kmeans"`` flight actions: UAV n's centroid
    of Lloyd's k-means of the MTs initialised at the UAVs' (x, y)
    (:func:`uavopt.policies.kmeans_centroids`, the k-means hover heuristic's own
    target) + a R_U2M, clipped to the area; the altitude as for ``"waypoint"``.
    ``valid (..., M)``: 0 for padded MTs, which are left out (default none)."""
    own = bk.asfloat(uav_pos, raw)[..., :2]
    mts = bk.asfloat(mt_pos, raw)[..., :2]
    return _shifted(sc, kmeans_centroids(mts, own, valid=valid), raw)


def _offset_target(sc: Scenario, uav_pos: Any, mt_pos: Any, w: Any, raw: Any) -> Any:
    """The centroid of the MTs weighted by ``w (..., N, M)`` (the UAV's own (x, y)
    where its weights sum to 0) + raw (a0, a1) R_U2M, clipped to the area."""
    own = bk.asfloat(uav_pos, raw)[..., :2]
    return _shifted(sc, weighted_centres(w, mt_pos, own), raw)


def _shifted(sc: Scenario, c: Any, raw: Any) -> Any:
    """``c (..., N, 2)`` + raw (a0, a1) R_U2M clipped to the area, at the raw altitude."""
    xp = bk.namespace(raw)
    x = xp.clip(c[..., 0] + sc.r_u2m * raw[..., 0], 0.0, sc.area_side)
    y = xp.clip(c[..., 1] + sc.r_u2m * raw[..., 1], 0.0, sc.area_side)
    return xp.stack([x, y, _altitude(sc, raw[..., 2])], axis=-1)


def _fly_to(sc: Scenario, uav_pos: Any, target: Any) -> Flight:
    """Speed, heading, pitch that fly straight towards ``target``, at most v_max,
    stopping on it (0, 0, 0 on the target itself)."""
    xp = bk.namespace(target)
    delta = target - uav_pos
    dx, dy, dz = delta[..., 0], delta[..., 1], delta[..., 2]
    # hypot without its infinite derivative at 0 (a UAV already on its target)
    h2 = dx * dx + dy * dy
    horiz = xp.sqrt(xp.where(h2 > 0, h2, 1.0)) * (h2 > 0)
    d2 = h2 + dz * dz
    dist = xp.sqrt(xp.where(d2 > 0, d2, 1.0)) * (d2 > 0)
    speed = xp.minimum(dist / sc.dt, xp.zeros_like(dist) + sc.v_max)
    heading = xp.arctan2(dy, xp.where(h2 > 0, dx, 1.0))
    heading = xp.where(heading >= np.pi, -np.pi, heading)
    pitch = xp.arctan2(dz, xp.where(d2 > 0, horiz, 1.0))
    return Flight(speed, heading, pitch)


def flight_target(
    sc: Scenario,
    layout: "ActionLayout",
    uav_pos: Any,
    mt_pos: Any,
    cover: Any,
    raw: Any,
    valid: Any = None,
) -> Any:
    """``(..., N, 3)`` [m] the target point of raw ``"waypoint"``, ``"centroid"``,
    ``"voronoi"`` or ``"kmeans"`` flight actions ``(..., N, 3)`` (the offsets scaled
    by :attr:`ActionLayout.flight_reach`). ``valid (..., M)``: 0 for MTs that are
    padding (:func:`uavopt.env.observe.pad_state`), left out of the centroids
    (their coverage is 0 already); default every MT real."""
    if layout.flight_reach != 1.0:
        xp = bk.namespace(raw)
        r = layout.flight_reach
        raw = xp.stack([raw[..., 0] * r, raw[..., 1] * r, raw[..., 2]], axis=-1)
    if layout.flight == "centroid":
        return centroid_target(sc, uav_pos, mt_pos, cover, raw)
    if layout.flight == "voronoi":
        return voronoi_target(sc, uav_pos, mt_pos, raw, valid)
    if layout.flight == "kmeans":
        return kmeans_target(sc, uav_pos, mt_pos, raw, valid)
    if layout.flight == "displacement":
        return displacement_target(sc, uav_pos, raw)
    return waypoint_target(sc, raw)


def flight_of(
    sc: Scenario, layout: "ActionLayout", uav_pos: Any, mt_pos: Any, cover: Any, raw: Any
) -> Flight:
    """Speed, heading, pitch ``(..., N)`` of raw flight actions ``(..., N, 3)`` under
    the layout's :attr:`~ActionLayout.flight` encoding (numpy or torch; ``mt_pos``
    is read by ``"centroid"``, ``"voronoi"`` and ``"kmeans"``, the coverage ``cover (..., N, M)`` by
    ``"centroid"`` only)."""
    if layout.flight == "velocity":
        return _flight(sc, uav_pos[..., 2], raw)
    return _fly_to(sc, uav_pos, flight_target(sc, layout, uav_pos, mt_pos, cover, raw))


def link_bias(layout: ActionLayout, channel: Channel) -> Any:
    """``(..., N, M)`` the offloading-score bias ``β · clip((SINR_dB(n, m) - max_n'
    SINR_dB(n', m)) / LINK_SPAN_DB, -1, 0)`` over the UAVs covering MT m (0 on an
    MT's best covering link, down to -β; 0 where UAV n does not cover m), β =
    :attr:`ActionLayout.link_prior`; the backend of ``channel``. Each UAV measures
    its own uplinks; the best one among the covering UAVs is what k-means'
    offloading (:func:`uavopt.policies.best_sinr_offload`) picks."""
    xp = bk.namespace(channel.sinr)
    cover = channel.cover
    db = 10.0 * xp.log10(xp.where(cover, channel.sinr, 1.0) + 1e-300)
    masked = xp.where(cover, db, -np.inf)
    top = masked.max(axis=-2, keepdims=True) if not bk.is_torch(db) else masked.amax(-2, True)
    rel = xp.where(cover, (db - xp.where(xp.isfinite(top), top, 0.0)) / LINK_SPAN_DB, 0.0)
    return layout.link_prior * xp.clip(rel, -1.0, 0.0)


def _masked_softmax(logits: Any, mask: Any, axis: int = -1) -> Any:
    """Softmax of ``logits`` over the entries where ``mask``; 0 elsewhere and on rows
    without any entry."""
    xp = bk.namespace(logits)
    neg = xp.where(mask, logits, -np.inf)
    top = (
        neg.max(axis=axis, keepdims=True)
        if not bk.is_torch(neg)
        else neg.amax(dim=axis, keepdim=True)
    )
    top = xp.where(xp.isfinite(top), top, 0.0)
    e = xp.where(mask, xp.exp(logits - top), 0.0)
    total = e.sum(axis=axis, keepdims=True) if not bk.is_torch(e) else e.sum(dim=axis, keepdim=True)
    return e / xp.where(total > 0, total, 1.0)


def decode_actions(
    sc: Scenario,
    state: State,
    actions: Any,
    channel: Channel,
    layout: ActionLayout | None = None,
) -> Decision:
    """The executed (argmax) decision of raw actions ``(..., N, A)`` in [-1, 1].

    Args:
        sc: the scenario.
        state: the slot's state (batch shape ``(...)``), numpy or torch.
        actions: raw actions, same backend; ``A`` = :func:`action_dim`.
        channel: the slot's :func:`uavopt.channel_state` (coverage and links).
        layout: decoding constants (default :class:`ActionLayout`).

    Returns:
        A :class:`uavopt.Decision` meeting every constraint of SPEC §2 and §6.

    Raises:
        ActionError: wrong shape, non-finite values or values outside [-1, 1].
    """
    layout = layout or ActionLayout(sc.n_uav, sc.n_mt)
    like = state.uav_pos
    actions = bk.asfloat(actions, like)
    batch = tuple(like.shape[:-2])
    _check(layout, actions, batch)
    xp = bk.namespace(like)
    n, m = sc.n_uav, sc.n_mt
    p = _split(layout, actions)
    speed, heading, pitch = flight_of(sc, layout, like, state.mt_pos, channel.cover, p["flight"])

    # offloading: the covering UAV with the best score, if it beats the local option
    raw = p["offload"] + link_bias(layout, channel) if layout.link_prior else p["offload"]
    score = xp.where(channel.cover, raw, -np.inf)  # (..., N, M)
    best = xp.argmax(score, axis=-2)  # (..., M)
    best_score = bk.take_along(score, best[..., None, :], axis=-2)[..., 0, :]
    offload = xp.where(best_score > layout.local_score, best, -1)
    off = offload >= 0
    serv = xp.where(off, offload, 0)

    # migration: the serving UAV's logits over keep and its linked neighbours
    targets, allowed = _migration_options(channel.links)
    idx = xp.broadcast_to(serv[..., None, :, None], (*batch, 1, m, n))
    mine = bk.take_along(p["migrate"], idx, axis=-3)[..., 0, :, :]  # (..., M, N_opt)
    ok = bk.take_along(allowed, xp.broadcast_to(serv[..., :, None], (*batch, m, n)), axis=-2)
    choice = xp.argmax(xp.where(ok, mine, -np.inf), axis=-1)  # (..., M)
    target = targets[serv, choice]
    migrate = xp.where(off & (choice > 0), target, -1)
    migrated = migrate >= 0
    exe = xp.where(migrated, migrate, offload)

    # shares: softmaxes over each UAV's served / migrated / executed tasks
    uav = bk.arange(n, serv)[:, None]
    served_by = (offload[..., None, :] == uav) & off[..., None, :]  # (..., N, M)
    mig_by = served_by & migrated[..., None, :]
    exe_by = (exe[..., None, :] == uav) & off[..., None, :]
    s = layout.share_scale

    def share(logit: Any, mask: Any, pool: float) -> Any:
        w = _masked_softmax(s * logit, mask, axis=-1) * pool  # (..., N, M)
        return w.sum(axis=-2) if not bk.is_torch(w) else w.sum(dim=-2)

    bw = share(p["bw"], served_by, sc.bw_uav)
    bw_mig = share(p["bw_mig"], mig_by, sc.bw_a2a)
    cpu = share(p["cpu"], exe_by, sc.f_uav)
    as_int = bk.as_int64
    return Decision(as_int(offload), as_int(migrate), bw, bw_mig, cpu, speed, heading, pitch)


class RelaxedDecision(NamedTuple):
    """The differentiable relaxation of a decision (torch tensors).

    Attributes:
        offload: ``(..., M, N+1)`` probabilities of {local, UAV 0, ..., UAV N-1}.
        migrate: ``(..., N, M, N)`` per source UAV and MT, probabilities of the
            options {keep, other UAVs in index order} (:func:`migration_targets`).
        execute: ``(..., N, M)`` probability that UAV k executes task m.
        bw, bw_mig, cpu: ``(..., N, M)`` expected shares [Hz, Hz, cycles/s] of UAV n
            for task m (uplink at the server, A2A at the source, CPU at the executor).
        speed, heading, pitch: ``(..., N)`` flight [m/s, rad, rad].
    """

    offload: Any
    migrate: Any
    execute: Any
    bw: Any
    bw_mig: Any
    cpu: Any
    speed: Any
    heading: Any
    pitch: Any


def _gumbel_softmax(logits: Any, mask: Any, tau: float, generator: Any) -> Any:
    import torch

    if generator is not None:
        u = torch.rand(logits.shape, generator=generator, dtype=logits.dtype)
        u = u.to(logits.device).clamp(1e-12, 1.0 - 1e-12)
        logits = logits - torch.log(-torch.log(u))
    return _masked_softmax(logits / tau, mask, axis=-1)


def relaxed_actions(
    sc: Scenario,
    state: State,
    actions: Any,
    channel: Channel,
    tau: float = 1.0,
    generator: Any = None,
    layout: ActionLayout | None = None,
) -> RelaxedDecision:
    """Differentiable relaxation of :func:`decode_actions` (torch).

    Args:
        actions: ``(..., N, A)`` torch tensor (may require grad).
        channel: coverage and links of the slot (tensors on ``actions``' device).
        tau: gumbel-softmax temperature (> 0); small is close to the argmax.
        generator: a ``torch.Generator`` for the gumbel noise; ``None`` gives the
            noise-free softmax (its argmax equals the executed decision).

    Returns:
        :class:`RelaxedDecision`.
    """
    import torch

    if tau <= 0:
        raise ValueError(f"tau must be > 0, got {tau}")
    layout = layout or ActionLayout(sc.n_uav, sc.n_mt)
    n, _m = sc.n_uav, sc.n_mt
    dev = actions.device
    actions = actions.to(torch.float64)
    uav_pos = torch.as_tensor(state.uav_pos, dtype=torch.float64, device=dev)
    cover = torch.as_tensor(channel.cover, device=dev)
    links = torch.as_tensor(channel.links, device=dev)
    p = _split(layout, actions)
    # keep sin(pitch) off ±1, where arcsin has an infinite derivative
    flight = torch.cat([p["flight"][..., :2], p["flight"][..., 2:].clamp(-1 + 1e-6, 1 - 1e-6)], -1)
    mt_pos = torch.as_tensor(state.mt_pos, dtype=torch.float64, device=dev)
    speed, heading, pitch = flight_of(sc, layout, uav_pos, mt_pos, cover, flight)

    # offloading over {local, UAV 0..N-1}
    local = torch.full_like(p["offload"][..., :1, :], layout.local_score)
    raw = p["offload"]
    if layout.link_prior:
        sinr = torch.as_tensor(channel.sinr, dtype=torch.float64, device=dev)
        raw = raw + link_bias(layout, channel._replace(cover=cover, sinr=sinr))
    scores = torch.cat([local, raw], dim=-2) * layout.offload_scale  # (..., N+1, M)
    opts = torch.cat([torch.ones_like(cover[..., :1, :]), cover], dim=-2)
    p_off = _gumbel_softmax(scores.transpose(-1, -2), opts.transpose(-1, -2), tau, generator)

    # migration options per source UAV, masked by its links
    targets, allowed = _migration_options(links)
    p_mig = _gumbel_softmax(
        p["migrate"], allowed[..., :, None, :].expand(p["migrate"].shape), tau, generator
    )  # (..., N_src, M, N_opt)
    onehot = torch.nn.functional.one_hot(targets, n).to(torch.float64)  # (N_src, N_opt, N_k)
    serve = p_off[..., 1:].transpose(-1, -2)  # (..., N, M)
    execute = torch.einsum("...nm,...nmj,njk->...km", serve, p_mig, onehot)
    migrating = serve * (1.0 - p_mig[..., 0])

    s = layout.share_scale

    def soft_share(logit: Any, weight: Any, pool: float) -> Any:
        e = weight * torch.exp(s * logit - (s * logit).amax(dim=-1, keepdim=True))
        return pool * e / e.sum(dim=-1, keepdim=True).clamp_min(1e-300)

    return RelaxedDecision(
        offload=p_off,
        migrate=p_mig,
        execute=execute,
        bw=soft_share(p["bw"], serve, sc.bw_uav),
        bw_mig=soft_share(p["bw_mig"], migrating, sc.bw_a2a),
        cpu=soft_share(p["cpu"], execute, sc.f_uav),
        speed=speed,
        heading=heading,
        pitch=pitch,
    )


def encode_decision(
    sc: Scenario,
    state: State,
    decision: Decision,
    channel: Channel,
    layout: ActionLayout | None = None,
    target: np.ndarray | None = None,
) -> np.ndarray:
    """Raw actions ``(..., N, A)`` in [-1, 1] whose :func:`decode_actions` is
    ``decision`` (numpy): how a heuristic's or a solver's decision is written as a
    demonstration for a learner.

    - flight (``"waypoint"``, ``"centroid"``, ``"voronoi"`` or ``"kmeans"`` layout): the
      target is where the decision moves the UAV, q(t+1) (clipped into the box), so the
      decoded flight is the same move; or ``target (..., N, 3)`` [m], the point a
      decision that flies straight towards it at min(v_max, distance / dt) is heading
      for (the same move, written as the demonstrator's intent: a hovering
      demonstrator's target stays put while the UAV travels); under the offset
      encodings a target more than R_U2M · flight_reach from the encoding's centroid
      is not representable and comes out clipped at that range;
    - offloading: an MT served by its best-similarity covering UAV gets scores
      0.05 + 0.95 δ_nm / g1 from every covering UAV (-1 from the others), so the
      argmax is the server and each score follows from the UAV's own link; any other
      served MT gets 1 from its server and -1 elsewhere; a local MT -1 everywhere
      (with :attr:`ActionLayout.link_prior` β: the best link's bias is 0 and the
      others' ≤ 0, so the graded argmax stays; 1 + bias ≥ 1 - β still beats the
      local score and every other UAV's -1 + bias ≤ -1);
    - migration: the one-hot of the chosen option (keep, or the target UAV);
    - shares: logits ``log(share / largest share) / share_scale`` over each UAV's
      tasks, clipped at -1 (ratios beyond e^share_scale are not representable and
      come out at that ratio); equal shares give logits 0.

    Raises:
        ValueError: a ``"velocity"`` layout (its heading wraps; not needed).
    """
    layout = layout or ActionLayout(sc.n_uav, sc.n_mt)
    if layout.flight == "velocity":
        raise ValueError(
            "encode_decision writes waypoint, centroid or voronoi actions; the layout's "
            "flight is 'velocity'"
        )
    n, m = sc.n_uav, sc.n_mt
    q = np.asarray(state.uav_pos, float)
    batch = q.shape[:-2]
    out = np.zeros((*batch, n, layout.dim))
    sl = layout.slices
    d = decision.to(None)
    nxt = clip_to_box(sc, fly(sc, q, d.speed, d.heading, d.pitch))
    if target is not None:
        nxt = np.asarray(target, float)
    fl = np.empty((*batch, n, 3))
    if layout.flight in OFFSET_FLIGHTS:
        zero = np.zeros((*batch, n, 3))
        base = flight_target(sc, layout, q, state.mt_pos, channel.cover, zero)[..., :2]
        fl[..., :2] = (nxt[..., :2] - base) / (sc.r_u2m * layout.flight_reach)
    else:
        fl[..., :2] = 2.0 * nxt[..., :2] / sc.area_side - 1.0
    fl[..., 2] = 2.0 * (nxt[..., 2] - sc.z_min) / (sc.z_max - sc.z_min) - 1.0
    if layout.flight == "displacement":  # a target beyond one slot's reach: clipped
        fl = (nxt - q) / (sc.v_max * sc.dt)
    out[..., sl["flight"]] = np.clip(fl, -1.0, 1.0)

    uav = np.arange(n)[:, None]
    off = d.offload >= 0
    served_by = (d.offload[..., None, :] == uav) & off[..., None, :]  # (..., N, M)
    # where an MT goes to its best-similarity covering UAV, every covering UAV's score
    # grows with its similarity to the MT (a rule each agent can follow from what it
    # observes of its own links); elsewhere the serving UAV scores 1, the rest -1
    cover = np.asarray(channel.cover)
    sim = np.where(cover, abg_similarity(sc, np.asarray(channel.sinr)), -1.0)  # (..., N, M)
    graded = np.where(cover, 0.05 + 0.95 * np.clip(sim, 0.0, None) / sc.abg_g1, -1.0)
    top = graded.max(axis=-2, keepdims=True)
    unique = ((graded == top).sum(axis=-2) == 1) & (np.argmax(graded, axis=-2) == d.offload)
    out[..., sl["offload"]] = np.where(
        (unique & off)[..., None, :], graded, np.where(served_by, 1.0, -1.0)
    )

    targets = migration_targets(n)  # (N_src, N_opt)
    serv = np.where(off, d.offload, 0)
    migrated = off & (d.migrate >= 0)
    # option j of the serving UAV whose target is the chosen UAV (0 = keep)
    opt = np.where(
        migrated[..., None],
        targets[serv] == np.where(migrated, d.migrate, -1)[..., None],
        np.arange(n) == 0,
    ).argmax(-1)  # (..., M)
    onehot = np.arange(n) == opt[..., None]  # (..., M, N_opt)
    mig = np.where(onehot[..., None, :, :], 1.0, -1.0) * np.ones((n, 1, 1))
    out[..., sl["migrate"]] = mig.reshape(*batch, n, m * n)

    exe = np.where(migrated, d.migrate, d.offload)
    exe_by = (exe[..., None, :] == uav) & off[..., None, :]

    def logits(share: np.ndarray, mask: np.ndarray) -> np.ndarray:
        w = np.where(mask, share[..., None, :], 0.0)  # (..., N, M)
        top = w.max(axis=-1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.log(w / np.where(top > 0, top, 1.0)) / layout.share_scale
        return np.where(mask & (w > 0), np.clip(z, -1.0, 0.0), 0.0)

    out[..., sl["bw"]] = logits(d.bw, served_by)
    out[..., sl["bw_mig"]] = logits(d.bw_mig, served_by & migrated[..., None, :])
    out[..., sl["cpu"]] = logits(d.cpu, exe_by)
    return out
