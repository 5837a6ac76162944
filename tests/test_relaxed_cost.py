"""The relaxed slot cost equals the model's cost on one-hot relaxations, and its
gradient reaches the actions."""

import numpy as np
import pytest
import torch

import uavopt
from uavopt.channel import channel_state
from uavopt.env.actions import RelaxedDecision, migration_targets, relaxed_actions
from uavopt.env.relaxed_cost import (
    relaxed_similarity,
    relaxed_slot_cost,
    smooth_semantic_penalty,
)

from .helpers import random_decision, random_state


def _valid(sc, state, rng):
    """A random decision that offloads to covering UAVs and migrates along links."""
    d = random_decision(sc, state, rng)
    ch = channel_state(sc, state.uav_pos, state.mt_pos)
    off = d.offload.copy()
    for b in np.ndindex(off.shape[:-1]):
        for m in range(sc.n_mt):
            if off[b][m] >= 0 and not ch.cover[b][off[b][m], m]:
                off[b][m] = -1
    mig = np.where(off >= 0, d.migrate, -1)
    for b in np.ndindex(off.shape[:-1]):
        for m in range(sc.n_mt):
            s, e = off[b][m], mig[b][m]
            if e >= 0 and (e == s or not ch.links[b][s, e]):
                mig[b][m] = -1
    pos = lambda x: np.where(x > 0, x, 0.1 * sc.bw_uav)  # noqa: E731
    return d.replace(offload=off, migrate=mig, bw=pos(d.bw), bw_mig=pos(d.bw_mig), cpu=pos(d.cpu))


def _one_hot(sc, d) -> RelaxedDecision:
    """The relaxation whose every probability is 0 or 1: the decision ``d`` itself
    (a slow loop over batch entries and tasks)."""
    n, m = sc.n_uav, sc.n_mt
    batch = d.offload.shape[:-1]
    off = np.zeros((*batch, m, n + 1))
    mig = np.zeros((*batch, n, m, n))
    exe = np.zeros((*batch, n, m))
    bw, bw_mig, cpu = (np.zeros((*batch, n, m)) for _ in range(3))
    targets = migration_targets(n)
    for b in np.ndindex(batch):
        for k in range(m):
            s, e = d.offload[b][k], d.migrate[b][k]
            off[b][k, s + 1] = 1.0
            mig[b][:, k, 0] = 1.0
            if s < 0:
                continue
            bw[b][s, k] = d.bw[b][k]
            if e >= 0:
                j = int(np.flatnonzero(targets[s] == e)[0])
                mig[b][s, k] = 0.0
                mig[b][s, k, j] = 1.0
                bw_mig[b][s, k] = d.bw_mig[b][k]
            ex = s if e < 0 else e
            exe[b][ex, k] = 1.0
            cpu[b][ex, k] = d.cpu[b][k]
    t = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    return RelaxedDecision(
        *(t(x) for x in (off, mig, exe, bw, bw_mig, cpu, d.speed, d.heading, d.pitch))
    )


@pytest.mark.parametrize("interference", ["coverage", "orthogonal"])
@pytest.mark.parametrize("n_uav", [1, 3])
def test_one_hot_relaxation_costs_what_the_model_charges(interference, n_uav):
    sc = uavopt.load_scenario("calibrated-v1").replace(
        interference=interference, n_uav=n_uav, n_mt=7
    )
    rng = np.random.default_rng(3)
    for _ in range(4):
        state = random_state(sc, rng, (5,))
        d = _valid(sc, state, rng)
        want = uavopt.evaluate_slot(sc, state, d).cost
        ts = state.to("cpu")
        ch = channel_state(sc, ts.uav_pos, ts.mt_pos)
        got = relaxed_slot_cost(sc, ts, _one_hot(sc, d), ch)
        np.testing.assert_allclose(got.numpy(), want, rtol=1e-10, atol=1e-12)
        sim = relaxed_similarity(sc, _one_hot(sc, d), ch)
        np.testing.assert_allclose(sim.numpy(), uavopt.evaluate_slot(sc, state, d).similarity)


def test_the_gradient_reaches_every_action_part():
    sc = uavopt.load_scenario("calibrated-v1")
    rng = np.random.default_rng(0)
    state = uavopt.reset(sc, rng, (4,))
    ts = state.to("cpu")
    ch = channel_state(sc, ts.uav_pos, ts.mt_pos)
    a = torch.empty(4, sc.n_uav, 3 + sc.n_mt * (4 + sc.n_uav), dtype=torch.float64)
    a = a.uniform_(-0.9, 0.9, generator=torch.Generator().manual_seed(1)).requires_grad_()
    rd = relaxed_actions(sc, ts, a, ch, tau=1.0)
    cost = relaxed_slot_cost(sc, ts, rd, ch)
    assert torch.isfinite(cost).all()
    cost.sum().backward()
    g = a.grad
    assert torch.isfinite(g).all()
    m, n = sc.n_mt, sc.n_uav
    parts = {"offload": slice(3, 3 + m), "bw": slice(3 + m + m * n, 3 + 2 * m + m * n)}
    parts["cpu"] = slice(3 + 3 * m + m * n, 3 + 4 * m + m * n)
    for name, sl in parts.items():
        assert g[..., sl].abs().sum() > 0, name


def test_the_smooth_semantic_penalty_is_the_step_in_the_limit():
    sc = uavopt.load_scenario("calibrated-v1")
    delta = np.array([sc.delta_th - 0.05, sc.delta_th, sc.delta_th + 0.05])
    np.testing.assert_allclose(
        smooth_semantic_penalty(sc, delta, 1e-4),
        [sc.pen_semantic, 0.5 * sc.pen_semantic, 0.0],
        atol=1e-9,
    )
    soft = smooth_semantic_penalty(sc, torch.tensor(delta), 0.02)
    assert torch.all(soft[:-1] > soft[1:])  # falls as δ rises
