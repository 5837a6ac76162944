"""Environments, action encoding, observations and the heterogeneous graph."""

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_seed_test

import uavopt
from uavopt.env import (
    ActionError,
    ActionLayout,
    BatchedEnv,
    UavSemComEnv,
    action_dim,
    build_graph,
    check_env,
    decode_actions,
    make,
    obs_dim,
    relaxed_actions,
)

torch = pytest.importorskip("torch")
PRESETS = ["calibrated-v1", "paper-v1"]


@pytest.mark.parametrize("preset", PRESETS)
def test_check_env_parallel(preset):
    check_env(UavSemComEnv(preset, horizon=25), steps=40)
    parallel_seed_test(lambda: UavSemComEnv(preset, horizon=25), num_cycles=30)


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("device", [None, "cpu"])
def test_check_env_batched(preset, device):
    check_env(BatchedEnv(preset, num_envs=3, horizon=15, device=device), steps=35)


def test_check_env_catches_faults(monkeypatch):
    env = BatchedEnv(num_envs=2, horizon=10)
    real = BatchedEnv.observe

    def nan_obs(self, es):
        out = real(self, es)
        obs = out.obs.copy()
        obs[..., 0] = np.nan
        return out.__class__(obs, out.state, out.graph, out.t)

    monkeypatch.setattr(BatchedEnv, "observe", nan_obs)
    with pytest.raises(AssertionError, match="obs holds non-finite"):
        check_env(env, steps=3)
    monkeypatch.setattr(BatchedEnv, "observe", real)
    real_reset = BatchedEnv.reset
    monkeypatch.setattr(BatchedEnv, "reset", lambda self, seed=None: real_reset(self, None))
    with pytest.raises(AssertionError, match="differ"):
        check_env(BatchedEnv(num_envs=2, horizon=10), steps=3)


def test_registry_and_versioned_names():
    env = make("uavopt/SemComMEC-v1", horizon=5)
    assert isinstance(env, UavSemComEnv) and env.metadata["name"].endswith("_v1")
    assert isinstance(make("uavopt/SemComMEC-batched-v1", num_envs=2), BatchedEnv)
    with pytest.raises(KeyError, match="registered"):
        make("uavopt/SemComMEC-v0")


def test_the_functional_api_is_the_stateful_one_without_state_in_the_env():
    """init/transition on EnvState values give the outputs reset/step give, and leave
    the environment object alone: a state can be stepped twice (branching)."""
    env = BatchedEnv(num_envs=2, seed=3, horizon=4)
    ref = BatchedEnv(num_envs=2, seed=3, horizon=4)
    es = env.init(3)
    out = ref.reset()
    np.testing.assert_array_equal(env.observe(es).obs, out.obs)
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (2, 3, env.layout.dim)) for _ in range(6)]
    for a in acts:  # across the horizon's automatic reset
        es2, o2, r2, _term, trunc2, info2 = env.transition(es, a)
        again = env.transition(es, a)  # es is a value: the same step again
        np.testing.assert_array_equal(again[1].obs, o2.obs)
        o, r, _t, trunc, info = ref.step(a)
        np.testing.assert_array_equal(o2.obs, o.obs)
        np.testing.assert_array_equal(o2.graph.edge_mu, o.graph.edge_mu)
        np.testing.assert_array_equal(r2, r)
        np.testing.assert_array_equal(trunc2, trunc)
        assert ("final" in info2) == ("final" in info)
        es = es2
    assert env._es is None  # the functional calls never touched the stateful API
    with pytest.raises(RuntimeError, match="reset"):
        env.state


def test_auto_reset_at_the_horizon():
    env = BatchedEnv(num_envs=2, seed=1, horizon=3)
    env.reset()
    zeros = np.zeros((2, 3, env.layout.dim))
    for t in range(3):
        out, reward, term, trunc, info = env.step(zeros)
        assert not term.any() and trunc.all() == (t == 2)
    assert "final" in info and (out.t == 0).all() and (info["final"].t == 3).all()
    assert reward.shape == (2, 3)
    np.testing.assert_array_equal(reward[:, 0], info["metrics"].reward)


def test_torch_outputs_on_the_chosen_device_equal_numpy():
    a, b = BatchedEnv(num_envs=4, seed=3), BatchedEnv(num_envs=4, seed=3, device="cpu")
    oa, ob = a.reset(), b.reset()
    assert isinstance(ob.obs, torch.Tensor) and ob.obs.dtype == torch.float64
    raw = np.random.default_rng(0).uniform(-1, 1, (4, 3, a.layout.dim))
    for _ in range(3):
        oa, ra, *_ = a.step(raw)
        ob, rb, *_ = b.step(torch.as_tensor(raw))
    np.testing.assert_allclose(ob.obs.numpy(), oa.obs, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(rb.numpy(), ra, rtol=1e-11)
    for x, y in zip(ob.graph, oa.graph, strict=True):
        np.testing.assert_allclose(x.numpy(), y, rtol=1e-11, atol=1e-12)


# --- actions -------------------------------------------------------------------------


def _setup(preset, seed, batch=(16,), **over):
    sc = uavopt.load_scenario(preset, **over)
    rng = np.random.default_rng(seed)
    state = uavopt.reset(sc, rng, batch)
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    raw = rng.uniform(-1, 1, (*batch, sc.n_uav, action_dim(sc)))
    # exact edges of the box too
    raw[rng.random(raw.shape) < 0.05] = 1.0
    raw[rng.random(raw.shape) < 0.05] = -1.0
    return sc, state, ch, raw


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    preset=st.sampled_from(PRESETS),
    n_uav=st.integers(1, 5),
    n_mt=st.integers(1, 14),
    r=st.sampled_from([150.0, 500.0, 2000.0]),
    flight=st.sampled_from(
        ["waypoint", "centroid", "velocity", "voronoi", "kmeans", "displacement"]
    ),
)
def test_executed_decisions_meet_every_constraint(seed, preset, n_uav, n_mt, r, flight):
    sc, state, ch, raw = _setup(preset, seed, n_uav=n_uav, n_mt=n_mt, r_u2m=r, r_u2u=r)
    layout = ActionLayout(sc.n_uav, sc.n_mt, flight=flight)
    dec = decode_actions(sc, state, raw, ch, layout)
    uavopt.check_decision(sc, state, dec)  # coverage, links, shares, budgets, flight
    m = uavopt.evaluate_slot(sc, state, dec)
    commanded = uavopt.mobility.fly(sc, state.uav_pos, dec.speed, dec.heading, dec.pitch)
    z = commanded[..., 2]
    assert np.all((z >= sc.z_min - 1e-6) & (z <= sc.z_max + 1e-6))  # altitude kept
    if flight != "velocity":  # the whole box is kept
        assert not uavopt.mobility.box_violation(sc, commanded).any()
        assert int(np.sum(m.violations["boundary"])) == 0
    assert np.isfinite(m.latency).all()


@pytest.mark.parametrize("preset", PRESETS)
def test_waypoint_flight_flies_to_the_target_and_hovers_there(preset):
    sc, state, ch, raw = _setup(preset, 3, batch=(64,))
    dec = decode_actions(sc, state, raw, ch)
    a = raw[..., :3]
    target = np.stack(
        [
            (a[..., 0] + 1) / 2 * sc.area_side,
            (a[..., 1] + 1) / 2 * sc.area_side,
            sc.z_min + (a[..., 2] + 1) / 2 * (sc.z_max - sc.z_min),
        ],
        -1,
    )
    dist = np.linalg.norm(target - state.uav_pos, axis=-1)
    np.testing.assert_allclose(dec.speed, np.minimum(sc.v_max, dist / sc.dt), rtol=1e-12)
    nxt = uavopt.mobility.fly(sc, state.uav_pos, dec.speed, dec.heading, dec.pitch)
    # on the segment towards the target, v_max dt along it (or on it)
    step = np.minimum(sc.v_max * sc.dt, dist)[..., None]
    want = state.uav_pos + (target - state.uav_pos) / np.maximum(dist, 1e-300)[..., None] * step
    np.testing.assert_allclose(nxt, want, atol=1e-9)
    # a constant action: after enough slots every UAV sits on its target, speed 0
    env = BatchedEnv(sc, num_envs=8, seed=1)
    env.reset()
    const = np.broadcast_to(raw[:8], (8, sc.n_uav, raw.shape[-1])).copy()
    for _ in range(40):
        _, _, _, _, info = env.step(const)
    np.testing.assert_allclose(info["decision"].speed, 0.0, atol=1e-9)
    np.testing.assert_allclose(env.state.uav_pos, target[:8], atol=1e-6)


def _aimed_at(sc, state, ch, b, n, flight):
    """The MTs whose centroid the zero offset of ``flight`` sends UAV n of entry b to
    (loop-per-entity reference): those it covers, or those nearer to it than to any
    other UAV in the plane (first UAV on ties)."""
    if flight == "centroid":
        return np.flatnonzero(ch.cover[b, n])
    q, p = state.uav_pos[b, :, :2], state.mt_pos[b, :, :2]
    owner = [int(np.argmin([np.hypot(*(p[m] - q[k])) for k in range(sc.n_uav)]))
             for m in range(sc.n_mt)]  # fmt: skip
    return [m for m in range(sc.n_mt) if owner[m] == n]


@pytest.mark.parametrize("flight", ["centroid", "voronoi"])
def test_offset_flight_at_zero_aims_at_its_centroid(flight):
    sc, state, ch, raw = _setup("calibrated-v1", 5, batch=(32,))
    layout = ActionLayout(sc.n_uav, sc.n_mt, flight=flight)
    zero = np.zeros_like(raw)
    zero[..., 2] = -1.0  # z_min
    dec = decode_actions(sc, state, zero, ch, layout)
    nxt = uavopt.mobility.fly(sc, state.uav_pos, dec.speed, dec.heading, dec.pitch)
    for b in range(32):
        for n in range(sc.n_uav):
            mts = state.mt_pos[b, _aimed_at(sc, state, ch, b, n, flight), :2]
            c = mts.mean(0) if len(mts) else state.uav_pos[b, n, :2]
            goal = np.array([*c, sc.z_min])
            d = np.linalg.norm(goal - state.uav_pos[b, n])
            # v_max dt closer to the centroid (or on it)
            want = max(d - sc.v_max * sc.dt, 0.0)
            assert np.linalg.norm(goal - nxt[b, n]) == pytest.approx(want, abs=1e-6)


@pytest.mark.parametrize(("flight", "seed"), [("voronoi", 1), ("kmeans", 1), ("kmeans", 11)])
def test_offset_flight_at_zero_flown_every_slot_is_kmeans_hover(flight, seed):
    sc = uavopt.load_scenario("calibrated-v1")
    layout = ActionLayout(sc.n_uav, sc.n_mt, flight=flight)
    # flown every slot with k-means offloading, it is the k-means hover heuristic
    # (voronoi: from this start; kmeans: from any, its target is the heuristic's own)
    rng_a, rng_b = np.random.default_rng(2), np.random.default_rng(2)
    a = b = uavopt.reset(sc, np.random.default_rng(seed))
    for _ in range(30):
        ch_b = uavopt.channel_state(sc, b.uav_pos, b.mt_pos)
        mine = decode_actions(sc, b, encode_decision_zero_flight(sc, b, ch_b, layout), ch_b, layout)
        a, _ = uavopt.step(sc, a, uavopt.policies.kmeans_hover(sc, a), rng_a)
        b, _ = uavopt.step(sc, b, mine, rng_b)
    np.testing.assert_allclose(b.uav_pos, a.uav_pos, atol=1e-6)


def test_kmeans_flight_target_is_the_same_on_torch():
    from uavopt.env.actions import kmeans_target

    sc, state, _ch, raw = _setup("calibrated-v1", 6, batch=(8,))
    want = kmeans_target(sc, state.uav_pos, state.mt_pos, raw[..., :3])
    got = kmeans_target(sc, torch.as_tensor(state.uav_pos), torch.as_tensor(state.mt_pos),
                        torch.as_tensor(raw[..., :3]))  # fmt: skip
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("flight", ["centroid", "voronoi", "kmeans"])
def test_flight_reach_scales_the_offset_and_round_trips(flight):
    from uavopt.env import encode_decision
    from uavopt.env.actions import flight_target

    sc, state, ch, raw = _setup("calibrated-v1", 9, batch=(16,))
    full = ActionLayout(sc.n_uav, sc.n_mt, flight=flight)
    near = ActionLayout(sc.n_uav, sc.n_mt, flight=flight, flight_reach=0.1)
    fl = raw[..., :3]
    zero = np.zeros_like(fl)
    base = flight_target(sc, full, state.uav_pos, state.mt_pos, ch.cover, zero)
    # unclipped, the target moves by a · 0.1 · R_U2M from the encoding's centroid
    got = flight_target(sc, near, state.uav_pos, state.mt_pos, ch.cover, fl)
    inside = (got[..., :2] > 0) & (got[..., :2] < sc.area_side)
    want = base[..., :2] + 0.1 * sc.r_u2m * fl[..., :2]
    np.testing.assert_allclose(got[..., :2][inside], want[inside], atol=1e-9)
    # the same as the full reach fed a tenth of the offset; the altitude unscaled
    scaled = fl * np.array([0.1, 0.1, 1.0])
    np.testing.assert_allclose(
        got, flight_target(sc, full, state.uav_pos, state.mt_pos, ch.cover, scaled), atol=1e-9
    )
    # a target within reach is written back as the raw offset that decodes to it
    d = decode_actions(sc, state, raw, ch, near)
    back = encode_decision(sc, state, d, ch, near, target=got)
    both = inside.all(-1)
    np.testing.assert_allclose(back[..., :2][both], fl[..., :2][both], atol=1e-9)
    with pytest.raises(ValueError, match="flight_reach must lie in"):
        ActionLayout(sc.n_uav, sc.n_mt, flight=flight, flight_reach=0.0)
    with pytest.raises(ValueError, match="offset encodings"):
        ActionLayout(sc.n_uav, sc.n_mt, flight="waypoint", flight_reach=0.5)


def encode_decision_zero_flight(sc, state, ch, layout):
    """k-means hover's offloading and shares with the voronoi flight a = (0, 0, -1)."""
    from uavopt.env import encode_decision

    raw = encode_decision(sc, state, uavopt.policies.kmeans_hover(sc, state), ch, layout)
    raw[..., :3] = [0.0, 0.0, -1.0]
    return raw


def test_encode_decision_round_trips_heuristics_and_kkt_allocations():
    from solvers import allocate
    from uavopt.env import encode_decision

    sc = uavopt.load_scenario("calibrated-v1")
    rng = np.random.default_rng(7)
    state = uavopt.reset(sc, rng, batch=(32,))
    for _ in range(4):
        state, _ = uavopt.step(sc, state, uavopt.policies.kmeans_hover(sc, state), rng)
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    greedy = uavopt.policies.greedy(sc, state)
    # a third of the served tasks migrated to a linked UAV, exact KKT shares
    other = (greedy.offload + 1) % sc.n_uav
    serv = np.where(greedy.offload >= 0, greedy.offload, 0)
    linked = ch.links[np.arange(32)[:, None], serv]  # (B, M, N): the server's links
    ok = np.take_along_axis(linked, other[..., None], axis=2)[..., 0]
    mig = np.where((greedy.offload >= 0) & ok & (rng.random(ok.shape) < 0.33), other, -1)
    kkt = allocate(sc, state, greedy.offload, mig).decision
    assert (kkt.migrate >= 0).any()
    for d, flight in itertools.product(
        (uavopt.policies.kmeans_hover(sc, state), greedy, kkt),
        ("waypoint", "centroid", "voronoi", "kmeans", "displacement"),
    ):
        if flight == "kmeans" and (d is kkt or d is greedy):
            continue  # they hover: beyond R_U2M of the k-means centroid, clipped
        layout = ActionLayout(sc.n_uav, sc.n_mt, flight=flight)
        raw = encode_decision(sc, state, d, ch, layout)
        assert raw.min() >= -1 and raw.max() <= 1
        back = decode_actions(sc, state, raw, ch, layout)
        np.testing.assert_array_equal(back.offload, d.offload)
        np.testing.assert_array_equal(back.migrate, d.migrate)
        for f in ("bw", "bw_mig", "cpu"):
            np.testing.assert_allclose(getattr(back, f), getattr(d, f), rtol=1e-9, atol=1e-3)
        m, m2 = uavopt.evaluate_slot(sc, state, d), uavopt.evaluate_slot(sc, state, back)
        np.testing.assert_allclose(m2.uav_pos_next, m.uav_pos_next, atol=1e-9)
        np.testing.assert_allclose(m2.cost, m.cost, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="waypoint"):
        encode_decision(sc, state, greedy, ch, ActionLayout(sc.n_uav, sc.n_mt, flight="velocity"))


def test_decoding_follows_the_documented_rules():
    sc, state, ch, raw = _setup("calibrated-v1", 0, batch=(64,))
    lay = uavopt.env.ActionLayout(sc.n_uav, sc.n_mt, flight="velocity")
    dec = decode_actions(sc, state, raw, ch, lay)
    sl = lay.slices
    np.testing.assert_allclose(dec.speed, sc.v_max * (raw[..., 0] + 1) / 2)
    score = np.where(ch.cover, raw[..., sl["offload"]], -np.inf)
    for b in range(64):
        for m in range(sc.n_mt):
            best = int(np.argmax(score[b, :, m]))
            want = best if score[b, best, m] > lay.local_score else -1
            assert dec.offload[b, m] == want
            if want >= 0:  # uplink share: softmax over the server's served MTs
                served = dec.offload[b] == want
                logit = lay.share_scale * raw[b, want, sl["bw"]]
                w = np.exp(logit[served] - logit[served].max())
                share = dict(zip(np.flatnonzero(served), w / w.sum() * sc.bw_uav, strict=True))
                np.testing.assert_allclose(dec.bw[b, m], share[m], rtol=1e-12)


def _link_bias_reference(sc, ch, beta):
    """Loop-per-entity SPEC reading of the link bias: per MT, per covering UAV, β times
    the clipped SINR shortfall [dB] below the best covering UAV, / 10 dB."""
    out = np.zeros(ch.sinr.shape)
    for idx in np.ndindex(ch.sinr.shape[:-2]):
        for m in range(sc.n_mt):
            cov = [n for n in range(sc.n_uav) if ch.cover[idx][n, m]]
            if not cov:
                continue
            best = max(10 * math.log10(ch.sinr[idx][n, m]) for n in cov)
            for n in cov:
                short = (10 * math.log10(ch.sinr[idx][n, m]) - best) / 10.0
                out[idx][n, m] = beta * min(max(short, -1.0), 0.0)
    return out


def test_link_prior_zero_action_offloads_to_the_best_link_and_keeps_decisions_representable():
    from uavopt.env import encode_decision
    from uavopt.env.actions import link_bias

    sc, state, ch, raw = _setup("calibrated-v1", 5, batch=(24,), r_u2m=600.0)
    assert (ch.cover.sum(-2) >= 2).mean() > 0.3  # many MTs have a choice of UAV
    lay = ActionLayout(sc.n_uav, sc.n_mt, local_score=-1.0, link_prior=1.5, flight="voronoi")
    np.testing.assert_allclose(link_bias(lay, ch), _link_bias_reference(sc, ch, 1.5), atol=1e-12)
    zero = np.zeros_like(raw)
    dec = decode_actions(sc, state, zero, ch, lay)
    np.testing.assert_array_equal(dec.offload, uavopt.policies.best_sinr_offload(sc, state))
    # uniform raw scores: the decoding follows score + bias, documented rule
    dec = decode_actions(sc, state, raw, ch, lay)
    score = np.where(ch.cover, raw[..., lay.slices["offload"]] + link_bias(lay, ch), -np.inf)
    best = np.argmax(score, axis=-2)
    top = np.take_along_axis(score, best[..., None, :], -2)[..., 0, :]
    np.testing.assert_array_equal(dec.offload, np.where(top > lay.local_score, best, -1))
    # every MT to its worst covering UAV (against the bias), and some local: representable
    worst = np.argmin(np.where(ch.cover, ch.sinr, np.inf), axis=-2)
    covered = ch.cover.any(-2)
    rng = np.random.default_rng(3)
    off = np.where(covered & (rng.random(covered.shape) < 0.8), worst, -1)
    kmeans = uavopt.policies.kmeans_hover(sc, state)
    want = dataclasses.replace(kmeans, offload=off, migrate=np.full_like(off, -1))
    for layout in (lay, ActionLayout(sc.n_uav, sc.n_mt, local_score=0.0, link_prior=0.99)):
        back = decode_actions(sc, state, encode_decision(sc, state, want, ch, layout), ch, layout)
        np.testing.assert_array_equal(back.offload, off)
    with pytest.raises(ValueError, match="link_prior must lie in"):
        ActionLayout(sc.n_uav, sc.n_mt, local_score=0.0, link_prior=1.0)


def test_bad_actions_name_the_problem():
    sc, state, ch, raw = _setup("calibrated-v1", 0, batch=(2,))
    raw[1, 2, 5] = 1.5
    with pytest.raises(ActionError, match=r"uav_2, component 5 of 'offload'"):
        decode_actions(sc, state, raw, ch)
    with pytest.raises(ActionError, match="expected"):
        decode_actions(sc, state, raw[..., :-1], ch)
    env = UavSemComEnv(horizon=3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="no action for agent"):
        env.step({"uav_0": np.zeros(action_dim(env.scenario))})


@pytest.mark.parametrize(
    "flight", ["waypoint", "centroid", "velocity", "voronoi", "kmeans", "displacement"]
)
def test_relaxed_gradients_reach_every_action_component(flight):
    # large radii: every MT is covered by every UAV and every pair is linked
    sc, state, _ch, raw = _setup("calibrated-v1", 4, batch=(8,), r_u2m=5000.0, r_u2u=5000.0)
    layout = ActionLayout(sc.n_uav, sc.n_mt, flight=flight)
    st_t = state.to("cpu")
    ch_t = uavopt.channel_state(sc, st_t.uav_pos, st_t.mt_pos)
    raw = raw * 0.9  # inside the box: no flat clip
    if flight == "centroid":  # offsets of at most 100 m (R_U2M is 5 km here)
        raw[..., :2] *= 100.0 / sc.r_u2m
    if flight in ("voronoi", "kmeans"):  # of at most 1 m: a cell's centroid can lie near a wall
        raw[..., :2] *= 1.0 / sc.r_u2m
    if flight == "displacement":  # UAVs off the walls (the episode starts them on one)
        pos = st_t.uav_pos.clone()
        pos[..., 2] = 0.5 * (sc.z_min + sc.z_max)
        pos[..., :2] = pos[..., :2].clamp(100.0, sc.area_side - 100.0)
        st_t = st_t.replace(uav_pos=pos)
        ch_t = uavopt.channel_state(sc, st_t.uav_pos, st_t.mt_pos)
        raw[..., :3] *= 0.5  # moves of at most 25 m: inside the altitude range
    a = torch.tensor(raw, requires_grad=True)
    gen = torch.Generator().manual_seed(0)
    relaxed = relaxed_actions(sc, st_t, a, ch_t, tau=0.7, generator=gen, layout=layout)
    weights = torch.Generator().manual_seed(1)
    loss = sum((x * torch.rand(x.shape, generator=weights, dtype=x.dtype)).sum() for x in relaxed)
    loss.backward()
    assert torch.isfinite(a.grad).all()
    dead = (a.grad == 0).nonzero().tolist()
    assert not dead, f"components without gradient: {dead[:10]}"


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize(("local_score", "link_prior"), [(0.0, 0.0), (-1.0, 1.5)])
def test_noise_free_relaxation_argmax_is_the_executed_decision(preset, local_score, link_prior):
    sc, state, ch, raw = _setup(preset, 2, batch=(32,), r_u2m=600.0)
    lay = ActionLayout(sc.n_uav, sc.n_mt, local_score=local_score, link_prior=link_prior)
    dec = decode_actions(sc, state, raw, ch, lay)
    st_t = state.to("cpu")
    ch_t = uavopt.channel_state(sc, st_t.uav_pos, st_t.mt_pos)
    rel = relaxed_actions(sc, st_t, torch.as_tensor(raw), ch_t, tau=1.0, layout=lay)
    np.testing.assert_array_equal(rel.offload.argmax(-1).numpy() - 1, dec.offload)
    targets = uavopt.env.migration_targets(sc.n_uav)
    serv = np.where(dec.offload >= 0, dec.offload, 0)
    opt = np.take_along_axis(rel.migrate.numpy(), serv[:, None, :, None], axis=1)[:, 0].argmax(-1)
    want = np.where((dec.offload >= 0) & (opt > 0), targets[serv, opt], -1)
    np.testing.assert_array_equal(want, dec.migrate)
    np.testing.assert_allclose(rel.speed.numpy(), dec.speed, rtol=1e-12)


# --- observations and graph ------------------------------------------------------------


def test_observation_layout_and_masks():
    sc = uavopt.load_scenario(r_u2m=300.0, r_u2u=400.0)
    env = BatchedEnv(sc, num_envs=32, seed=5)
    out = env.reset()
    assert out.obs.shape == (32, 3, obs_dim(sc))
    ch = uavopt.channel_state(sc, env.state.uav_pos, env.state.mt_pos)
    mts = out.obs[..., 8 + 4 * 2 :].reshape(32, 3, sc.n_mt, 7)
    np.testing.assert_array_equal(mts[..., 0], ch.cover)
    assert np.all(mts[~ch.cover] == 0)  # out of range: all zero
    rel = (env.state.mt_pos[:, None] - env.state.uav_pos[:, :, None]) / sc.r_u2m
    np.testing.assert_allclose(mts[..., 1:4][ch.cover], rel[ch.cover])
    np.testing.assert_allclose(mts[..., 6][ch.cover], ch.plos[ch.cover])
    nb = out.obs[..., 8 : 8 + 8].reshape(32, 3, 2, 4)
    np.testing.assert_array_equal(nb[:, 0, :, 0], ch.links[:, 0, 1:])  # uav_0's others: 1, 2
    np.testing.assert_allclose(out.obs[..., 6], 1.0)  # full battery
    # all_mts: the same where covered, every MT's block filled beyond R_U2M
    full = BatchedEnv(sc, num_envs=32, seed=5, all_mts=True).reset().obs
    np.testing.assert_array_equal(full[..., : 8 + 4 * 2], out.obs[..., : 8 + 4 * 2])
    every = full[..., 8 + 4 * 2 :].reshape(32, 3, sc.n_mt, 7)
    np.testing.assert_array_equal(every[ch.cover], mts[ch.cover])
    np.testing.assert_array_equal(every[..., 0], ch.cover)  # the mask stays coverage
    np.testing.assert_allclose(every[..., 1:4], rel)  # out of range too
    assert (~ch.cover).any()


@pytest.mark.parametrize("n_mt", [6, 10, 14])
def test_graph_pads_to_m_max(n_mt):
    sc = uavopt.load_scenario(n_mt=n_mt)
    env = BatchedEnv(sc, num_envs=4, seed=0, m_max=14)
    g = env.reset().graph
    assert g.mt_x.shape == (4, 14, 3) and g.adj_mu.shape == (4, 3, 14)
    assert g.edge_mu.shape == (4, 3, 14, 5) and g.edge_uu.shape == (4, 3, 3, 5)
    assert g.mt_mask[:, :n_mt].all() and not g.mt_mask[:, n_mt:].any()
    assert not g.adj_mu[..., n_mt:].any() and np.all(g.edge_mu[..., n_mt:, :] == 0)
    assert not g.adj_uu[:, np.arange(3), np.arange(3)].any()  # no self loops
    ch = uavopt.channel_state(sc, env.state.uav_pos, env.state.mt_pos)
    np.testing.assert_array_equal(g.adj_mu[..., :n_mt], ch.cover)
    np.testing.assert_allclose(g.edge_mu[..., :n_mt, 3][ch.cover], ch.plos[ch.cover])
    with pytest.raises(ValueError, match="m_max=4 is smaller"):
        build_graph(sc, env.state, ch, np.zeros((4, 3, 3)), m_max=4)


@pytest.mark.parametrize("m_max", [None, 14])
def test_graph_spec_and_observation_blocks_match_what_is_built(m_max):
    from uavopt.env.observe import (
        OBS_MT_FEATURES,
        OBS_NEIGHBOUR_FEATURES,
        UAV_FEATURES,
        HeteroGraph,
        build_graph,
        graph_spec,
        obs_dim,
        observe,
    )

    sc, state, ch, _raw = _setup("calibrated-v1", 5, batch=(4,))
    vel = np.zeros((4, sc.n_uav, 3))
    g = build_graph(sc, state, ch, vel, m_max=m_max)
    spec = graph_spec(sc.n_uav, m_max or sc.n_mt)
    assert tuple(spec) == HeteroGraph._fields
    for name, (shape, kind) in spec.items():
        x = getattr(g, name)
        assert x.shape == (4, *shape), name
        assert (x.dtype == bool) == (kind == "bool"), name
    obs = observe(sc, state, ch, vel)
    assert obs.shape == (4, sc.n_uav, obs_dim(sc))
    # the MT blocks: mask first, then the named entries, zero where not covered
    u, b, c = len(UAV_FEATURES), len(OBS_NEIGHBOUR_FEATURES), len(OBS_MT_FEATURES)
    mt = obs[..., u + b * (sc.n_uav - 1) :].reshape(4, sc.n_uav, sc.n_mt, c)
    np.testing.assert_array_equal(mt[..., OBS_MT_FEATURES.index("mask")], ch.cover)
    task = mt[..., OBS_MT_FEATURES.index("task")]
    want = np.where(ch.cover, state.task_bits[:, None, :] / sc.task_bits_max, 0.0)
    np.testing.assert_allclose(task, want)


def test_batched_env_output_and_channel_are_the_current_slots():
    from uavopt.env import BatchedEnv

    sc = uavopt.load_scenario("calibrated-v1")
    env = BatchedEnv(sc, num_envs=3, seed=4)
    with pytest.raises(RuntimeError, match="reset"):
        env.output()
    first = env.reset()
    again = env.output()
    np.testing.assert_array_equal(again.obs, first.obs)
    np.testing.assert_array_equal(again.state, first.state)
    raw = np.zeros((3, sc.n_uav, env.layout.dim))
    stepped = env.step(raw)[0]
    np.testing.assert_array_equal(env.output().obs, stepped.obs)
    ch = uavopt.channel_state(sc, env.state.uav_pos, env.state.mt_pos)
    np.testing.assert_array_equal(env.channel.cover, ch.cover)


def test_displacement_flight_hovers_at_zero_and_moves_one_slots_reach():
    sc = uavopt.load_scenario("calibrated-v1")
    state = uavopt.reset(sc, np.random.default_rng(4), (6,))
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    layout = ActionLayout(sc.n_uav, sc.n_mt, flight="displacement")
    raw = np.zeros((6, sc.n_uav, layout.dim))
    d = decode_actions(sc, state, raw, ch, layout)
    np.testing.assert_array_equal(d.speed, 0.0)  # a = 0 hovers
    raw[..., 0] = 1.0  # east at full reach: v_max (clipped at the east wall)
    d = decode_actions(sc, state, raw, ch, layout)
    nxt = uavopt.mobility.clip_to_box(
        sc, uavopt.mobility.fly(sc, state.uav_pos, d.speed, d.heading, d.pitch)
    )
    want = np.minimum(state.uav_pos[..., 0] + sc.v_max * sc.dt, sc.area_side)
    np.testing.assert_allclose(nxt[..., 0], want, atol=1e-6)
    np.testing.assert_allclose(nxt[..., 1:], state.uav_pos[..., 1:], atol=1e-6)
