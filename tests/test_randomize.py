"""Randomised scenarios (uavopt/randomize.py) and training on them: the ranges and
their errors, the padding of observations, states and actions against loop
references, the environment's per-episode draws, the padding being invisible to the
HAN encoder, the critic and the afterstate features, and a randomised training run
that resumes exactly and whose policy serves every M of its range."""

import dataclasses

import numpy as np
import pytest
import torch

import uavopt
from rl.config import get_config
from rl.han import HANEncoder, local_neighbourhood
from rl.nets import Critic, afterstate_features, layout_of
from rl.policy import evaluate_policy, load_policy
from rl.train import dims_of, train
from tests.rl_common import SC, TC, TINY
from uavopt.channel import channel_state
from uavopt.env import BatchedEnv
from uavopt.env.actions import (
    ActionError,
    ActionLayout,
    flight_target,
    pad_actions,
    slice_actions,
)
from uavopt.env.batched import EnvState
from uavopt.env.observe import (
    OBS_MT_FEATURES,
    build_graph,
    global_state,
    observe,
    pad_obs,
    pad_state,
    padded_state_dim,
)
from uavopt.randomize import ScenarioRanges, parse_ranges
from uavopt.scenario import ScenarioError

RANGES = {"n_mt": (6, 9), "bw_uav": (5e6, 4e7), "f_uav": (2.5e9, 1e10), "delta_th": (0.7, 0.85)}


# -- the ranges -------------------------------------------------------------------


def test_parse_ranges_reads_the_cli_form_and_names_bad_items():
    assert parse_ranges("n_mt=6:14, bw_uav=5e6:4e7") == {"n_mt": (6.0, 14.0), "bw_uav": (5e6, 4e7)}
    for bad in ("n_mt=6", "n_mt6:14", "bw_uav=a:b", " , "):
        with pytest.raises(ScenarioError, match="randomize"):
            parse_ranges(bad)


@pytest.mark.parametrize(
    "ranges, match",
    [
        ({"n_uav": (2, 4)}, "cannot be drawn"),  # fixes the networks' sizes
        ({"area_side": (500, 900)}, "cannot be drawn"),
        ({"n_mt": (9, 6)}, "lo > hi"),
        ({"n_mt": (6, 9.5)}, "integers"),
        ({"delta_th": (0.5, 1.5)}, "delta_th"),  # the scenario rejects the upper end
        ({"bw_uav": (0.0, 1e7)}, "bw_uav"),
        ({"f_uav": "fast"}, "two numbers"),
        ({"n_mt": (6, 9)}, "outside the range"),  # the base's M = 10 is evaluated on
    ],
)
def test_bad_ranges_name_the_field(ranges, match):
    with pytest.raises(ScenarioError, match=match):
        ScenarioRanges(SC, ranges)


SC7 = SC.replace(n_mt=7)


def test_draws_are_seeded_and_stay_in_their_ranges():
    r = ScenarioRanges(SC7, RANGES)
    a = [r.draw(np.random.default_rng(4)) for _ in range(1)] + [
        r.draw(g) for g in [np.random.default_rng(5)] for _ in range(40)
    ]
    b = r.draw(np.random.default_rng(4))
    assert a[0] == b  # same seed, same scenario
    ms = {s.n_mt for s in a}
    assert ms <= set(range(6, 10)) and len(ms) == 4  # every integer of 6..9 drawn
    for s in a:
        assert 5e6 <= s.bw_uav <= 4e7 and 2.5e9 <= s.f_uav <= 1e10 and 0.7 <= s.delta_th <= 0.85
        assert s.area_side == SC.area_side and s.n_uav == SC.n_uav  # the rest is the base's
    assert r.m_max == 9 and ScenarioRanges(SC, {"bw_uav": (1e7, 2e7)}).m_max == SC.n_mt


# -- padding against loop references ------------------------------------------------


def _slot(sc, seed):
    rng = np.random.default_rng(seed)
    st = uavopt.reset(sc, rng, (3,))
    ch = channel_state(sc, st.uav_pos, st.mt_pos)
    vel = rng.uniform(-sc.v_max, sc.v_max, st.uav_pos.shape)
    return st, ch, vel


def test_pad_obs_and_pad_state_match_a_loop_reference():
    sc, m_max = SC7, 11
    st, ch, vel = _slot(sc, 0)
    n, m = sc.n_uav, sc.n_mt
    obs, state = observe(sc, st, ch, vel), global_state(sc, st, ch, vel)
    po, ps = pad_obs(obs, m, m_max), pad_state(state, n, m, m_max)
    c = len(OBS_MT_FEATURES)
    assert po.shape == (3, n, obs.shape[-1] + c * (m_max - m))
    assert np.array_equal(po[..., : obs.shape[-1]], obs) and not po[..., obs.shape[-1] :].any()
    assert ps.shape == (3, padded_state_dim(n, m_max))
    for b in range(3):  # rebuild the padded state entry by entry
        ref = list(state[b, : 8 * n])
        for j in range(m_max):
            ref += list(state[b, 8 * n + 3 * j : 8 * n + 3 * j + 3]) if j < m else [0.0] * 3
        for block in (0, 1):  # coverage, then gain, (N, M) each
            start = 8 * n + 3 * m + block * n * m
            for i in range(n):
                for j in range(m_max):
                    ref.append(state[b, start + i * m + j] if j < m else 0.0)
        ref += list(state[b, 8 * n + 3 * m + 2 * n * m :])
        ref += [1.0 if j < m else 0.0 for j in range(m_max)]
        assert np.array_equal(ps[b], np.array(ref))
    with pytest.raises(ValueError, match="entries"):
        pad_state(state[:, :-1], n, m, m_max)


def test_slice_and_pad_actions_invert_each_other_block_by_block():
    big = ActionLayout(3, 9)
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, (5, 3, big.dim))
    small, cut = slice_actions(big, a, 6)
    assert small.n_mt == 6 and cut.shape == (5, 3, small.dim)
    for name, sl in small.slices.items():  # each block is the big one's first MTs
        src = a[..., big.slices[name]]
        if name == "migrate":
            want = src.reshape(5, 3, 9, 3)[:, :, :6].reshape(5, 3, 18)
        else:
            want = src if name == "flight" else src[..., :6]
        assert np.array_equal(cut[..., sl], want)
    back = pad_actions(small, cut, 9)
    assert np.array_equal(slice_actions(big, back, 6)[1], cut)
    assert not back[..., big.slices["bw"]][..., 6:].any()
    with pytest.raises(ValueError, match=r"1\.\.9"):
        slice_actions(big, a, 10)
    with pytest.raises(ActionError, match="M_max=9"):  # actions of the drawn M's width
        slice_actions(big, cut, 6)


# -- the environment ---------------------------------------------------------------


def test_the_environment_draws_a_scenario_per_episode_and_pads_its_outputs():
    r = ScenarioRanges(SC7, RANGES)
    env = BatchedEnv(num_envs=2, seed=3, horizon=2, ranges=r)
    out = env.reset()
    seen, rng = [], np.random.default_rng(0)
    for _ in range(8):
        sc = env.scenario_of()
        seen.append(sc)
        a = rng.uniform(-1, 1, (2, 3, env.layout.dim))
        # the padded actions decode as the drawn scenario's own environment decodes
        # their first n_mt MTs
        own = BatchedEnv(sc, num_envs=2, horizon=2)
        small, cut = slice_actions(env.layout, a, sc.n_mt)
        assert small == own.layout
        d_pad = env.decode(a)
        es = env.env_state
        d_own = own.decode(cut, EnvState(es.sim, es.velocity, es.rng))
        for f in dataclasses.fields(d_pad):
            assert np.array_equal(getattr(d_pad, f.name), getattr(d_own, f.name)), f.name
        out = env.step(a)[0]
        assert out.obs.shape == (2, 3, 8 + 4 * 2 + 7 * 9)
        assert out.state.shape == (2, padded_state_dim(3, 9)) and out.graph.mt_x.shape[-2] == 9
        m = env.scenario_of().n_mt
        assert out.graph.mt_mask[..., :m].all() and not out.graph.mt_mask[..., m:].any()
    assert len({s for s in seen}) == 4  # one draw per two-slot episode
    again = BatchedEnv(num_envs=2, seed=3, horizon=2, ranges=r)
    again.reset()
    assert again.scenario_of() == seen[0]
    # a state_dict carries the episode's scenario
    copy = BatchedEnv(num_envs=2, seed=99, horizon=2, ranges=r)
    o2 = copy.load_state_dict(env.state_dict())
    assert copy.scenario_of() == env.scenario_of() and np.array_equal(o2.obs, out.obs)
    with pytest.raises(ValueError, match="ranges disagree"):
        BatchedEnv(SC, num_envs=2).load_state_dict(env.state_dict())


# -- the learner: padding is invisible ------------------------------------------------


def test_the_han_encoder_ignores_the_padding():
    sc, m_max = SC.replace(n_mt=7), 12
    st, ch, vel = _slot(sc, 2)
    obs = torch.as_tensor(observe(sc, st, ch, vel), dtype=torch.float32)
    big = torch.as_tensor(pad_obs(observe(sc, st, ch, vel), 7, m_max), dtype=torch.float32)
    torch.manual_seed(0)
    enc = HANEncoder(*(8, 1, 1, 3, 5), 16, 2)
    a = enc(local_neighbourhood(obs, 3, 7))
    b = enc(local_neighbourhood(big, 3, m_max))
    assert torch.allclose(a, b, atol=1e-6)


def _padded_inputs(cfg, sc, m_max, seed):
    st, ch, vel = _slot(sc, seed)
    state = pad_state(global_state(sc, st, ch, vel), sc.n_uav, sc.n_mt, m_max)
    g = build_graph(sc, st, ch, vel, m_max)

    def t(x):
        x = np.asarray(x)
        return torch.as_tensor(x) if x.dtype == bool else torch.as_tensor(x).float()

    return st, {"state": t(state), **{k: t(getattr(g, k)) for k in g._fields}}


@pytest.mark.parametrize(
    "name, preset",
    [
        ("han-matd3", "uavopt-v5"),  # HAN critic with the state (han_skip)
        ("han-matd3", "paper"),  # HAN critic without it: the graph's mt_mask
        ("hybrid-han-matd3", "uavopt-v5"),  # no share entries
        ("matd3", "uavopt-v5"),  # MLP critic
        ("maddpg", "paper"),
    ],
)
def test_the_critic_ignores_the_paddings_action_entries(name, preset):
    cfg = get_config(name, preset, **TINY)
    r = ScenarioRanges(SC7, {"n_mt": (6, 9)})
    dims = dims_of(SC7, cfg, r)
    assert dims.padded and dims.n_mt == 9
    torch.manual_seed(0)
    critic = Critic(cfg, dims)
    _, inp = _padded_inputs(cfg, SC.replace(n_mt=6), 9, 4)
    g = torch.Generator().manual_seed(1)
    a = torch.rand((3, 3, dims.act_dim), generator=g) * 2 - 1
    layout = layout_of(3, 9, cfg)
    b = a.clone()
    for name_, sl in layout.slices.items():  # new values on the padding's entries only
        if name_ == "flight" or sl.start >= dims.act_dim:
            continue
        width = b[..., sl].shape[-1]
        per = width // 9
        b[..., sl.start + 6 * per : sl.stop] = torch.rand(3, 3, 3 * per, generator=g) * 2 - 1
    assert not torch.equal(a, b)
    c = a.clone()
    c[..., 3 + 5] = -c[..., 3 + 5]  # a real MT's offloading score (MT 5 of 6)
    with torch.no_grad():
        assert torch.equal(critic(inp, a), critic(inp, b))
        assert not torch.equal(critic(inp, a), critic(inp, c))  # real entries count


def test_padded_afterstate_features_are_the_real_mts_ones():
    cfg = get_config("han-matd3", "uavopt-v5", **TINY)  # the k-means flight encoding
    sc, m_max = SC.replace(n_mt=7), 10
    plain = dims_of(sc, cfg)
    padded = dims_of(sc, cfg, ScenarioRanges(sc, {"n_mt": (6, m_max)}))
    st, ch, vel = _slot(sc, 5)
    state = global_state(sc, st, ch, vel)
    big = pad_state(state, 3, 7, m_max)
    rng = np.random.default_rng(2)
    raw = rng.uniform(-1, 1, (3, 3, plain.act_dim))
    f = afterstate_features(plain, torch.as_tensor(state), torch.as_tensor(raw))
    a_big = pad_actions(layout_of(3, 7, cfg), raw, m_max)[..., : padded.act_dim]
    g = afterstate_features(padded, torch.as_tensor(big), torch.as_tensor(a_big))
    n, m = 3, 7
    assert torch.allclose(f[:, : 3 * n], g[:, : 3 * n])  # the UAVs' next positions
    for k in (0, 1):  # distances, then elevation sines, (N, M) each
        fk = f[:, 3 * n + k * n * m : 3 * n + (k + 1) * n * m].reshape(3, n, m)
        gk = g[:, 3 * n + k * n * m_max : 3 * n + (k + 1) * n * m_max].reshape(3, n, m_max)
        assert torch.allclose(fk, gk[..., :m]) and not gk[..., m:].any()
    # the k-means target leaves padding out: as on the real MTs alone
    layout = layout_of(3, m_max, cfg)
    p = np.concatenate([st.mt_pos, np.zeros((3, m_max - m, 3))], axis=-2)
    valid = np.arange(m_max) < m
    cover = np.zeros((3, 3, m_max), bool)
    t_pad = flight_target(sc, layout, st.uav_pos, p, cover, raw[..., :3], valid)
    t_own = flight_target(sc, layout_of(3, m, cfg), st.uav_pos, st.mt_pos, cover[..., :m],
                          raw[..., :3])  # fmt: skip
    assert np.allclose(t_pad, t_own)


# -- training on randomised scenarios -----------------------------------------------


def test_a_randomised_run_resumes_exactly_and_serves_every_m(tmp_path):
    cfg = get_config("han-matd3", "uavopt-v5", **TINY)
    tc = dataclasses.replace(TC, steps=64, eval_every=32, randomize={"n_mt": (6, 9), **{
        k: RANGES[k] for k in ("bw_uav", "delta_th")}})  # fmt: skip
    full = train(cfg, SC7, 2, tc, tmp_path / "a", progress=False)
    train(cfg, SC7, 2, tc, tmp_path / "b", progress=False, stop_after=28)
    resumed = train(cfg, SC7, 2, tc, tmp_path / "b", progress=False)
    a, b = load_policy(full.policy), load_policy(resumed.policy)
    sa, sb = a.actor.state_dict(), b.actor.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert a.dims.padded and a.dims.n_mt == 9
    assert a.meta["train"]["randomize"]["n_mt"] == [6.0, 9.0]
    for m in (6, 7, 9):  # one policy, every M of its range (and the base's M = 10 not)
        rows = evaluate_policy(SC.replace(n_mt=m), a, [0], horizon=2)
        assert np.isfinite(rows[0]["return"])
    for m in (5, 10):  # outside its training range 6..9
        with pytest.raises(ValueError, match=r"M in 6\.\.9"):
            a.check(SC.replace(n_mt=m))
    # a checkpoint of another randomisation is another run's
    other = dataclasses.replace(tc, randomize={"n_mt": (6, 8)})
    with pytest.raises(ValueError, match="another run"):
        train(cfg, SC7, 2, other, tmp_path / "b", progress=False)


def test_sac_learners_are_refused_with_randomisation(tmp_path):
    from rl.config import ConfigError

    tc = dataclasses.replace(TC, randomize={"n_mt": (6, 9)})
    with pytest.raises(ConfigError, match="SAC"):
        train(get_config("masac", **TINY), SC7, 0, tc, tmp_path / "m", progress=False)


def test_the_attention_figure_reads_the_shipped_randomised_policy(tmp_path):
    from rl.reproduce import RANDOMIZED, attention_figure

    pol = load_policy(RANDOMIZED)
    assert pol.dims.padded and (pol.dims.m_min, pol.dims.n_mt) == (6, 14)
    got = attention_figure(tmp_path / "a.png", policy=RANDOMIZED, seeds=(2, 4), horizon=20)
    assert (tmp_path / "a.png").stat().st_size > 0
    beta = np.array(got["beta"])
    assert beta.shape == (3, 2) and np.allclose(beta.sum(-1), 1.0, atol=1e-3)
    uu, uu_any = np.array(got["uu"]), np.array(got["uu_any"])
    slots, slots_any = np.array(got["slots"]), np.array(got["slots_any"])
    assert np.all(slots <= slots_any) and slots.sum() > 0  # seeds 2 and 4 link 3 UAVs
    assert np.array_equal(np.isnan(uu), slots == 0)  # blank exactly where never linked
    assert np.array_equal(np.isnan(uu_any), slots_any == 0)
    for i in np.flatnonzero(slots.sum(1)):  # N = 3: two neighbours are both of them
        assert np.nansum(uu[i]) == pytest.approx(1.0, abs=1e-4)
