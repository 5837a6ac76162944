"""Heuristic policies do what their docs say."""

import itertools

import numpy as np
import pytest

import uavopt
from tests.helpers import random_state
from uavopt import policies


def test_greedy_picks_the_best_covering_uav():
    sc = uavopt.load_scenario("paper-v1", r_u2m=400.0)
    state = random_state(sc, np.random.default_rng(1), (16,))
    dec = policies.greedy(sc, state)
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    for b in range(16):
        for m in range(sc.n_mt):
            cov = [n for n in range(sc.n_uav) if ch.cover[b, n, m]]
            want = max(cov, key=lambda n: ch.sinr[b, n, m]) if cov else -1
            assert dec.offload[b, m] == want
    assert (dec.migrate == -1).all() and (dec.speed == 0).all()


def test_equal_shares_split_each_pool_evenly():
    sc = uavopt.load_scenario()
    offload = np.array([0, 0, 1, -1, 0, 2, 2, 1, 1, 1])
    migrate = np.array([1, -1, -1, 2, -1, 0, -1, -1, -1, -1])  # MT 3 is local: ignored
    bw, bw_mig, cpu = policies.equal_shares(sc, offload, migrate)
    np.testing.assert_allclose(bw[[0, 1, 4]], sc.bw_uav / 3)
    np.testing.assert_allclose(bw[[2, 7, 8, 9]], sc.bw_uav / 4)
    assert bw[3] == 0 and cpu[3] == 0 and bw_mig[3] == 0
    np.testing.assert_allclose(bw_mig[[0, 5]], sc.bw_a2a)  # one migration per source
    # executing UAVs: 0 <- {1, 4, 5}, 1 <- {0, 2, 7, 8, 9}, 2 <- {6}
    np.testing.assert_allclose(cpu[[1, 4, 5]], sc.f_uav / 3)
    np.testing.assert_allclose(cpu[[0, 2, 7, 8, 9]], sc.f_uav / 5)
    np.testing.assert_allclose(cpu[6], sc.f_uav)


def test_kmeans_hover_settles_over_the_centroids():
    sc = uavopt.load_scenario()
    rng = np.random.default_rng(4)
    state = uavopt.reset(sc, rng)
    for _ in range(60):
        state, _m = uavopt.step(sc, state, policies.kmeans_hover(sc, state), rng)
    cent = policies.kmeans_centroids(state.mt_pos[:, :2], state.uav_pos[:, :2])
    gap = np.linalg.norm(state.uav_pos[:, :2] - cent, axis=-1)
    assert gap.max() < 3 * sc.mt_speed_mean * sc.dt + 1.0  # tracking slowly drifting MTs
    np.testing.assert_allclose(state.uav_pos[:, 2], sc.z_min)


def test_kmeans_hover_beats_greedy_on_similarity():
    """Hovering over the MTs' centroids is what makes δ ≥ δ_th reachable (SPEC §11)."""
    from uavopt.rollout import run_episode

    sc = uavopt.load_scenario()
    sims = {
        name: np.mean(
            [run_episode(sc, policies.POLICIES[name], s, horizon=30).summary["sem_ok"]
             for s in range(4)]
        )
        for name in ["greedy", "kmeans"]
    }  # fmt: skip
    assert sims["kmeans"] > sims["greedy"]


def test_state_where_and_index():
    sc = uavopt.load_scenario()
    a = uavopt.reset(sc, np.random.default_rng(0), (4,))
    b = uavopt.reset(sc, np.random.default_rng(1), (4,))
    mask = np.array([True, False, True, False])
    c = a.where(mask, b)
    np.testing.assert_array_equal(c.uav_pos[0], b.uav_pos[0])
    np.testing.assert_array_equal(c.uav_pos[1], a.uav_pos[1])
    assert c.index(2).batch_shape == ()
    # stack is index's inverse, over any batch shape
    d = uavopt.State.stack([c.index(i) for i in range(4)], (2, 2))
    assert d.batch_shape == (2, 2)
    for (i, j), k in zip(np.ndindex(2, 2), range(4), strict=True):
        for f in ("uav_pos", "task_bits", "battery", "t"):
            np.testing.assert_array_equal(getattr(d.index((i, j)), f), getattr(c.index(k), f))


def test_run_episode_hook_sees_every_slot_and_state_after_follows_it():
    from uavopt.rollout import run_episode, state_after

    sc = uavopt.load_scenario("calibrated-v1")
    seen = []
    ep = run_episode(sc, uavopt.policies.kmeans_hover, 3, 12,
                     on_slot=lambda t, s, d, m, nxt: seen.append((t, s, d, m, nxt)))  # fmt: skip
    assert [t for t, *_ in seen] == list(range(12))
    assert sum(float(m.reward) for *_, m, _n in seen) == pytest.approx(ep.summary["return"])
    for (_t, _s, _d, _m, nxt), (_t2, s2, *_rest) in itertools.pairwise(seen):
        np.testing.assert_array_equal(nxt.uav_pos, s2.uav_pos)
    # by hand: the same draws in the same order
    rng = np.random.default_rng(3)
    st = uavopt.reset(sc, rng)
    for _ in range(12):
        st, _m = uavopt.step(sc, st, uavopt.policies.kmeans_hover(sc, st), rng)
    got = state_after(sc, uavopt.policies.kmeans_hover, 3, 12)
    np.testing.assert_array_equal(got.uav_pos, st.uav_pos)
    np.testing.assert_array_equal(got.task_bits, st.task_bits)
    np.testing.assert_array_equal(state_after(sc, uavopt.policies.kmeans_hover, 3, 0).mt_pos,
                                  uavopt.reset(sc, np.random.default_rng(3)).mt_pos)  # fmt: skip


def test_run_episode_resets_a_policy_with_memory_first():
    from uavopt.rollout import run_episode

    class Counting:
        def __init__(self):
            self.slots, self.resets = 0, 0

        def reset(self):
            self.resets += 1
            self.slots = 0

        def __call__(self, sc, state):
            self.slots += 1
            return uavopt.policies.kmeans_hover(sc, state)

    sc = uavopt.load_scenario("calibrated-v1")
    pol = Counting()
    a = run_episode(sc, pol, 0, 4).summary
    b = run_episode(sc, pol, 0, 4).summary
    assert pol.resets == 2 and pol.slots == 4 and a == b


def test_kmeans_high_is_kmeans_hover_at_z_max():
    """The same horizontal targets as k-means hover, at z_max; on calibrated-v1 the
    higher altitude raises the uplink SINR along k-means' own path (docs/history.md)."""
    from uavopt.channel import channel_state
    from uavopt.rollout import run_episode

    sc = uavopt.load_scenario("calibrated-v1")
    rng = np.random.default_rng(3)
    state = uavopt.reset(sc, rng)
    for _ in range(40):
        dec = policies.kmeans_high(sc, state)
        low = policies.kmeans_hover(sc, state)
        np.testing.assert_array_equal(dec.offload, low.offload)
        state, _m = uavopt.step(sc, state, dec, rng)
    np.testing.assert_allclose(state.uav_pos[:, 2], sc.z_max)
    ep = run_episode(sc, policies.kmeans_hover, 0, horizon=40, record=True)
    up, mt = ep.uav_path[1:].copy(), ep.mt_path[1:]
    low = channel_state(sc, up, mt)
    up[..., 2] = sc.z_max
    high = channel_state(sc, up, mt)
    assert (high.plos > low.plos).all()
    assert np.median(high.sinr[high.cover]) > np.median(low.sinr[low.cover])


@pytest.mark.parametrize("policy", ["kmeans", "greedy"])
def test_cost_terms_split_an_episodes_cost_by_its_slots(policy):
    """cost_terms: the latency, energy and similarity parts of Σ_t C(t) from the
    summary sum to the episode's cost, and each equals the sum over its slots of
    that term of C(t) (a L_total, b E_total, -c δ)."""
    from uavopt.cost import cost_weights
    from uavopt.rollout import cost_terms, run_episode

    sc = uavopt.load_scenario("calibrated-v1")
    ep = run_episode(sc, policies.POLICIES[policy], 2, horizon=7, record=True)
    terms = cost_terms(sc, ep.summary, slots=7)
    assert sum(terms.values()) == pytest.approx(ep.summary["cost"], rel=1e-12, abs=1e-12)
    a, b, c = cost_weights(sc)
    assert terms["latency"] == pytest.approx(a * sum(r["latency_total"] for r in ep.slots))
    assert terms["energy"] == pytest.approx(b * sum(r["energy_total"] for r in ep.slots))
    assert terms["similarity"] == pytest.approx(-c * sum(r["similarity"] for r in ep.slots))


def test_every_shipped_record_states_its_heuristic_prior():
    """``heuristic_prior`` in each shipped record is what its policy's own config says
    (:func:`rl.scale_config.heuristic_prior`)."""
    import json
    from pathlib import Path

    from rl.policy import load_policy
    from rl.scale_config import heuristic_prior

    records = sorted((Path(__file__).resolve().parents[1] / "rl" / "policies").glob("*.json"))
    assert records
    for path in records:
        rec = json.loads(path.read_text())
        assert isinstance(rec.get("heuristic_prior"), bool), path.name
        assert rec["heuristic_prior"] == heuristic_prior(load_policy(path.stem).cfg), path.name
