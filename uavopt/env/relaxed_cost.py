"""The slot cost C(t) of a relaxed decision (torch, differentiable).

:func:`relaxed_slot_cost` evaluates SPEC §7-§9 on a
:class:`~uavopt.env.actions.RelaxedDecision`: each task's latency, energy and
similarity are the probability-weighted sums of their values on every option
(local, each serving UAV, each executing UAV, each migration link), with the
relaxation's expected shares. On a one-hot relaxation (every probability 0 or 1)
it is :func:`uavopt.slot.evaluate_slot`'s cost exactly (tested on random
decisions); in between it is a smooth surrogate whose gradient reaches every
action entry. The learners use it to take the known slot cost out of what their
critic must learn (:attr:`rl.config.ObjectiveConfig.known_cost`).

The penalties (SPEC §9: collision, boundary, battery, δ_th) are counts, with no
gradient, and are not part of it.
"""

from typing import Any

from .. import cost as C
from ..channel import Channel
from ..scenario import Scenario
from ..semantic import abg_similarity
from ..types import State
from .actions import RelaxedDecision, migration_targets

__all__ = ["relaxed_similarity", "relaxed_slot_cost", "smooth_semantic_penalty"]


def _weighted(p: Any, value_of: Any, share: Any) -> Any:
    """``p · value_of(share)`` with 0 where ``p`` is 0 (the share there may be 0 and
    its latency inf; the unused branch never reaches the gradient)."""
    import torch

    used = p > 0
    safe = torch.where(used, share, torch.ones_like(share))
    return torch.where(used, p * value_of(safe), torch.zeros_like(p))


def relaxed_slot_cost(sc: Scenario, state: State, rd: RelaxedDecision, channel: Channel) -> Any:
    """C(t) ``(...)`` of a relaxed decision at the slot's positions (SPEC §9).

    Args:
        sc: the scenario.
        state: the slot's state (torch tensors, batch ``(...)``); its task sizes
            and positions.
        rd: :func:`uavopt.env.actions.relaxed_actions`' output on that state.
        channel: :func:`uavopt.channel.channel_state` of the state (torch).

    Returns:
        ``(...)`` C(t) = a L_total + b E_total - c δ(t) with L, E and δ the
        probability-weighted sums described in the module doc.
    """
    import torch

    n = sc.n_uav
    u = torch.as_tensor(state.task_bits, dtype=rd.bw.dtype, device=rd.bw.device)
    p_loc = rd.offload[..., 0]  # (..., M)
    serve = rd.offload[..., 1:].transpose(-1, -2)  # (..., N, M)
    sinr = channel.sinr.to(rd.bw.dtype)
    uu = u[..., None, :]  # (..., 1, M)

    # ---- latency (SPEC §7) -------------------------------------------------------
    lat = p_loc * C.local_latency(sc, u) + (1.0 - p_loc) * C.encode_latency(sc, u)
    lat = lat + _weighted(serve, lambda w: C.uplink_latency(sc, uu, w, sinr), rd.bw).sum(-2)
    lat = lat + _weighted(rd.execute, lambda f: C.compute_latency(sc, uu, f), rd.cpu).sum(-2)
    if n > 1:
        targets = torch.as_tensor(migration_targets(n), device=u.device)  # (N, N_opt)
        src = torch.arange(n, device=u.device)[:, None]
        sinr_opt = channel.sinr_a2a.to(rd.bw.dtype)[..., src, targets][..., 1:]  # (..., N, N-1)
        p_move = serve[..., None] * rd.migrate[..., 1:]  # (..., N, M, N-1)
        w_mig = rd.bw_mig[..., None].expand(p_move.shape)

        def mig(w: Any) -> Any:
            return C.migration_latency(sc, u[..., None, :, None], w, sinr_opt[..., :, None, :])

        lat = lat + _weighted(p_move, mig, w_mig).sum((-3, -1))
    latency_total = lat.sum(-1)

    # ---- energy (SPEC §8) ----------------------------------------------------------
    mt_energy = p_loc * C.local_energy(sc, u) + (1.0 - p_loc) * C.encode_energy(sc, u)
    comp = rd.execute * C.compute_energy(sc, uu, rd.cpu)
    fly = sc.dt * C.propulsion_power(sc, rd.speed.to(rd.bw.dtype))
    energy_total = mt_energy.sum(-1) + comp.sum((-2, -1)) + fly.sum(-1)

    return C.slot_cost(sc, latency_total, energy_total, relaxed_similarity(sc, rd, channel))


def relaxed_similarity(sc: Scenario, rd: RelaxedDecision, channel: Channel) -> Any:
    """δ(t) ``(...)`` of a relaxed decision (SPEC §5): each MT's probability-weighted
    similarity over its serving options (0 when local), averaged over the MTs."""
    serve = rd.offload[..., 1:].transpose(-1, -2)  # (..., N, M)
    sinr = channel.sinr.to(rd.bw.dtype)
    return (serve * abg_similarity(sc, sinr)).sum(-2).mean(-1)


def smooth_semantic_penalty(sc: Scenario, similarity: Any, width: float) -> Any:
    """ϑ4 σ((δ_th - δ) / width): a smooth stand-in for the δ_th penalty ϑ4 [δ < δ_th]
    of SPEC §9 (the same at ``width`` → 0; half of it at δ = δ_th), numpy or torch."""
    from .. import backend as bk

    xp = bk.namespace(similarity)
    z = (sc.delta_th - similarity) / width
    return sc.pen_semantic / (1.0 + xp.exp(-z))
