"""Learners (rl/): shapes, CTDE locality, relaxed gradients, ablations, training,
resumption, seeding, the policy wrapper and the CLI. Everything is tiny."""

import csv
import dataclasses
import math

import numpy as np
import pytest
import torch
from torch.nn import functional as F

import uavopt
from rl.config import (
    ALGORITHMS,
    DEFAULT_PRESET,
    PRESETS,
    AlgoConfig,
    ConfigError,
    get_config,
    train_overrides,
)
from rl.han import HANEncoder, Neighbourhood, global_neighbourhood, local_neighbourhood
from rl.learner import Learner
from rl.nets import (
    GRAPH_FIELDS,
    Actor,
    Critic,
    afterstate_features,
    bc_loss,
    keep_bias,
    layout_of,
    squash,
    warmup_actions,
)
from rl.policy import LearnedPolicy, evaluate_policy, load_policy, shipped_policies
from rl.train import TrainConfig, dims_of, train
from uavopt.channel import channel_state
from uavopt.env.actions import decode_actions, relaxed_actions
from uavopt.env.observe import HeteroGraph, build_graph, global_state, observe
from uavopt.rollout import EPISODE_COLUMNS, run_episode

SC = uavopt.load_scenario("calibrated-v1")
NAMES = sorted(ALGORITHMS)
TINY = dict(batch_size=16, hidden=32, han_dim=16, han_heads=2)


def tiny(name: str, **kw) -> AlgoConfig:
    return get_config(name, **{**TINY, **kw})


def inputs(batch: tuple[int, ...], seed: int = 0) -> dict[str, torch.Tensor]:
    """Observations, global state and graph of random reset states, batch ``batch``."""
    rng = np.random.default_rng(seed)
    st = uavopt.reset(SC, rng, batch)
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    vel = rng.uniform(-SC.v_max, SC.v_max, st.uav_pos.shape)
    g = build_graph(SC, st, ch, vel)

    def t(x):
        x = torch.as_tensor(np.asarray(x))
        return x.float() if x.is_floating_point() else x

    out = {"obs": t(observe(SC, st, ch, vel)), "state": t(global_state(SC, st, ch, vel))}
    out.update({k: t(getattr(g, k)) for k in GRAPH_FIELDS})
    return out


# -- configuration -----------------------------------------------------------


def test_registry_holds_every_algorithm_and_the_paper_defaults():
    assert set(NAMES) == {
        "han-matd3",
        "matd3",
        "maddpg",
        "masac",
        "han-matd3-no-het",
        "han-matd3-no-fusion",
        "hybrid-han-matd3",
        "taught-han-matd3",
    }
    c = ALGORITHMS["han-matd3"]
    assert (c.actor_lr, c.critic_lr, c.gamma, c.tau) == (1e-4, 1e-3, 0.99, 0.005)
    assert (c.batch_size, c.buffer_size, c.policy_delay) == (256, 1_000_000, 2)


@pytest.mark.parametrize("name", ["han-matd3-no-het", "han-matd3-no-fusion", "hybrid-han-matd3"])
def test_variants_differ_from_the_full_model_only_in_their_field(name):
    full, var = ALGORITHMS["han-matd3"].to_dict(), ALGORITHMS[name].to_dict()
    diff = {k for k in full if full[k] != var[k]}
    want = {"hybrid-han-matd3": {"name", "allocation"}}.get(name, {"name", "han_variant"})
    assert diff == want


def test_presets_apply_to_every_algorithm_alike_and_are_recorded():
    for name in NAMES:
        paper, ours = get_config(name, "paper"), get_config(name)
        assert paper.preset == "paper" and ours.preset == DEFAULT_PRESET == "uavopt-v1"
        diff = {k for k, v in paper.to_dict().items() if ours.to_dict()[k] != v}
        own = {
            k for k, v in ALGORITHMS[name].to_dict().items() if v != AlgoConfig(name).to_dict()[k]
        }
        assert diff == (set(PRESETS["uavopt-v1"]["algo"]) - own) | {"preset"}
        for k in own:  # the registry's own choices survive the preset
            assert getattr(ours, k) == getattr(ALGORITHMS[name], k)
        # the registry's own choices survive the preset
        assert ours.update == ALGORITHMS[name].update
        assert ours.allocation == ALGORITHMS[name].allocation
    assert get_config("matd3", "paper") == dataclasses.replace(ALGORITHMS["matd3"], preset="paper")
    assert get_config("matd3", gamma=0.9).preset == "custom"
    assert get_config("matd3", gamma=PRESETS["uavopt-v1"]["algo"]["gamma"]).preset == "uavopt-v1"
    assert train_overrides("paper") == {"num_envs": 8, "updates_per_iter": 1, "warmup": 5000}
    with pytest.raises(ConfigError, match="unknown preset"):
        get_config("matd3", "fast")


def test_a_legacy_policy_record_decodes_with_the_papers_flight():
    # files written before the presets have no flight, share_scale or keep_bias keys
    legacy = {k: v for k, v in ALGORITHMS["han-matd3"].to_dict().items()}
    for key in ("flight", "share_scale", "keep_bias", "warmup_shares", "preset"):
        legacy.pop(key)
    cfg = AlgoConfig.from_dict(legacy)
    assert (cfg.flight, cfg.share_scale, cfg.keep_bias) == ("velocity", 4.0, 0.0)


@pytest.mark.parametrize("name", ["matd3", "hybrid-han-matd3"])
def test_warmup_actions_favour_keep_and_equal_shares(name):
    cfg = tiny(name)
    dims = dims_of(SC, cfg)
    a = warmup_actions(cfg, dims, 4000, torch.Generator().manual_seed(0))
    m, n = dims.n_mt, dims.n_uav
    assert a.shape == (4000, n, dims.act_dim) and a.abs().max() <= 1
    mig = a[..., 3 + m : 3 + m + m * n].unflatten(-1, (m, n))
    assert set(mig.unique().tolist()) == {-1.0, 1.0} and (mig.sum(-1) == 2 - n).all()
    keep = (mig.argmax(-1) == 0).float().mean().item()
    want = math.exp(cfg.keep_bias) / (math.exp(cfg.keep_bias) + n - 1)
    assert keep == pytest.approx(want, abs=0.01)
    if dims.act_dim > 3 + m + m * n:  # shares zero (equal)
        assert (a[..., 3 + m + m * n :] == 0).all()
    flight = a[..., :3]
    assert flight.min() < -0.95 and flight.max() > 0.95  # uniform elsewhere
    # an untrained actor is biased the same way: zero logits keep with that probability
    pre = torch.zeros(4000, n, dims.act_dim)
    act, _ = squash(cfg, dims, pre, "explore", torch.Generator().manual_seed(1))
    opt = act[..., 3 + m : 3 + m + m * n].unflatten(-1, (m, n)).argmax(-1)
    assert (opt == 0).float().mean().item() == pytest.approx(want, abs=0.01)


def test_straight_through_migration_is_one_hot_forward_and_relaxed_backward():
    soft_cfg = tiny("matd3", straight_through=False)
    st_cfg = tiny("matd3", straight_through=True)
    dims = dims_of(SC, st_cfg)
    m, n = dims.n_mt, dims.n_uav
    sl = slice(3 + m, 3 + m + m * n)
    pre = (torch.randn(4, n, dims.act_dim) * 2).requires_grad_(True)
    w = torch.randn(4, n, dims.act_dim)
    for mode in ("train", "target"):
        a_st, _ = squash(st_cfg, dims, pre, mode, torch.Generator().manual_seed(5))
        a_soft, _ = squash(soft_cfg, dims, pre, mode, torch.Generator().manual_seed(5))
        mig = a_st[..., sl].unflatten(-1, (m, n))
        assert set(mig.unique().tolist()) == {-1.0, 1.0} and (mig.sum(-1) == 2 - n).all()
        # the one-hot of the same relaxed sample
        want = a_soft[..., sl].unflatten(-1, (m, n)).argmax(-1)
        assert torch.equal(mig.argmax(-1), want)
        torch.testing.assert_close(a_st[..., : sl.start], a_soft[..., : sl.start])
        g_st = torch.autograd.grad((a_st * w).sum(), pre)[0]
        g_soft = torch.autograd.grad((a_soft * w).sum(), pre)[0]
        torch.testing.assert_close(g_st, g_soft)
        with torch.no_grad():  # the in-place path gives the same values
            a_ng, _ = squash(st_cfg, dims, pre, mode, torch.Generator().manual_seed(5))
        torch.testing.assert_close(a_ng, a_st.detach())


def test_bc_loss_is_zero_on_the_demonstration_and_reads_only_flagged_rows():
    cfg = tiny("matd3", demo="kmeans", bc_weight=1.0)
    dims = dims_of(SC, cfg)
    m, n = dims.n_mt, dims.n_uav
    g = torch.Generator().manual_seed(0)
    target = torch.rand((6, n, dims.act_dim), generator=g) * 1.6 - 0.8
    opt = torch.randint(0, n, (6, n, m), generator=g)
    target[..., 3 + m : 3 + m + m * n] = (2 * F.one_hot(opt, n) - 1).flatten(-2).float()
    serve = torch.rand((6, n, m), generator=g) < 0.5
    target[..., 3 : 3 + m] = serve.float() * 2 - 1  # hard offloading scores
    # pre-activations that reproduce the target (hard entries: a large margin)
    pre = torch.atanh(target.clamp(-0.8, 0.8))
    pre[..., 3 : 3 + m] = torch.where(serve, 30.0, -30.0)
    logits = 30.0 * F.one_hot(opt, n).float() - keep_bias(cfg, n, target)
    pre[..., 3 + m : 3 + m + m * n] = logits.flatten(-2)
    flag = torch.tensor([1.0, 1, 1, 0, 0, 0])
    assert bc_loss(cfg, dims, pre, target, flag).item() == pytest.approx(0.0, abs=1e-5)
    wrong = pre.clone()
    wrong[3:] = 0.0  # unflagged rows do not count
    assert bc_loss(cfg, dims, wrong, target, flag).item() == pytest.approx(0.0, abs=1e-5)
    assert bc_loss(cfg, dims, torch.zeros_like(pre), target, flag).item() > 0.1


def test_taught_learner_stores_flagged_demonstrations_and_decays_bc(tmp_path):
    cfg = tiny(
        "hybrid-han-matd3", demo="kmeans", demo_steps=16, bc_weight=1.0, bc_decay=4, bc_pretrain=3
    )
    lr = Learner(cfg, dims_of(SC, cfg))
    assert lr.bc_weight() == 1.0
    lr.updates = 2 * cfg.policy_delay
    assert lr.bc_weight() == pytest.approx(0.5)
    lr.updates = 100
    assert lr.bc_weight() == 0.0
    res = train(cfg, SC, 0, TC, tmp_path / "taught", progress=False)
    blob = torch.load(tmp_path / "taught" / "checkpoint.pt", weights_only=False)
    data = {k: v[: blob["buffer"]["size"]] for k, v in blob["buffer"]["data"].items()}
    # the first 16 transitions (4 iterations of 4 envs) carry the demonstrator's label;
    # 2 of the 4 environments executed it
    assert data["demo"][:16].sum().item() == 16 and data["demo"][16:].sum().item() == 0
    for i in range(4):
        rows = slice(4 * i, 4 * i + 4)
        executed, label = data["action"][rows], data["expert"][rows]
        assert torch.equal(executed[:2], label[:2]) and not torch.equal(executed[2:], label[2:])
    assert (data["expert"][16:] == 0).all()
    assert blob["learner"]["cloned"] == cfg.bc_pretrain
    assert np.isfinite(list(res.final_eval.values())).all()
    with pytest.raises(ConfigError, match="demonstrations"):
        get_config("matd3", bc_weight=1.0)


def test_bad_config_values_name_the_key():
    with pytest.raises(ConfigError, match="gamma"):
        get_config("han-matd3", gamma=1.5)
    with pytest.raises(ConfigError, match="unknown config keys"):
        get_config("han-matd3", gama=0.9)
    with pytest.raises(ConfigError, match="unknown algorithm"):
        get_config("ppo")
    with pytest.raises(ConfigError, match="local_score"):
        get_config("han-matd3", local_score=1.0)
    with pytest.raises(ConfigError, match="flight_prior needs"):
        get_config("han-matd3", flight="waypoint", flight_prior=1.0)
    with pytest.raises(ConfigError, match="n_step"):
        get_config("han-matd3", n_step=0)
    with pytest.raises(
        ConfigError, match=r"link_prior must lie in \[0, 1 - local_score\) = \[0, 1\)"
    ):
        get_config("han-matd3", link_prior=1.0)
    with pytest.raises(ConfigError, match="decision_features"):
        get_config("matd3", link_prior=0.5, decision_features=True)


def test_offload_prior_pulls_the_scores_to_the_best_link_rule():
    from rl.nets import offload_prior_loss

    with pytest.raises(ConfigError, match="offload_prior needs link_prior"):
        get_config("han-matd3", offload_prior=1.0)
    cfg = tiny("han-matd3", link_prior=0.5, offload_prior=2.0)
    dims = dims_of(SC, cfg)
    pre = torch.zeros(3, SC.n_uav, dims.act_dim)
    pre[1, :, 3 : 3 + SC.n_mt] = 20.0  # saturated scores: tanh = 1 on every MT
    pre[2, :, :3] = 5.0  # flight and other parts are not pulled
    pre[2, :, 3 + SC.n_mt :] = 5.0
    loss = offload_prior_loss(dims, pre)
    np.testing.assert_allclose(loss.numpy(), [0.0, SC.n_mt, 0.0], atol=1e-6)

    # and it reaches the actor's loss: with the pull, updates take the scores to 0
    def scores_after(weight):
        c = tiny("han-matd3", link_prior=0.5, offload_prior=weight, policy_delay=1,
                 batch_size=32, actor_lr=1e-2)  # fmt: skip
        learner = Learner(c, dims, seed=5)
        for step in range(20):
            learner.update(_batch(c, 32, step))
        with torch.no_grad():
            pre = learner.actor(inputs((16,), 99)["obs"])
        return offload_prior_loss(dims, pre).mean().item()

    assert scores_after(100.0) < 0.1 * scores_after(0.0)


def test_share_prior_pulls_the_shares_to_equal_ones():
    from rl.nets import share_prior_loss

    with pytest.raises(ConfigError, match="share_prior needs learned shares"):
        get_config("hybrid-han-matd3", share_prior=1.0)
    assert get_config("hybrid-han-matd3", preset="uavopt-v4").share_prior == 0.0
    assert get_config("han-matd3", preset="uavopt-v4").share_prior == 1.0
    cfg = tiny("han-matd3", share_prior=2.0)
    dims = dims_of(SC, cfg)
    start = 3 + SC.n_mt + SC.n_mt * SC.n_uav
    pre = torch.zeros(3, SC.n_uav, dims.act_dim)
    pre[1, :, start:] = 20.0  # saturated share logits: tanh = 1 on every entry
    pre[2, :, :start] = 5.0  # flight, offloading and migration are not pulled
    loss = share_prior_loss(dims, pre)
    np.testing.assert_allclose(loss.numpy(), [0.0, dims.act_dim - start, 0.0], atol=1e-6)
    assert dims.act_dim - start == 3 * SC.n_mt
    # zero logits decode to the equal shares of uavopt.policies.equal_shares
    layout = layout_of(SC.n_uav, SC.n_mt, cfg)
    st = uavopt.reset(SC, np.random.default_rng(2))
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    a = np.zeros((SC.n_uav, layout.dim))
    a[:, 3 : 3 + SC.n_mt] = 0.9  # every covered MT offloaded
    dec = decode_actions(SC, st, a, ch, layout)
    bw, _bw_mig, cpu = uavopt.policies.equal_shares(SC, dec.offload, dec.migrate)
    np.testing.assert_allclose(dec.bw, bw, rtol=1e-12)
    np.testing.assert_allclose(dec.cpu, cpu, rtol=1e-12)

    # and it reaches the actor's loss: with the pull, updates take the logits to 0
    def logits_after(weight):
        c = tiny("han-matd3", share_prior=weight, policy_delay=1, batch_size=32, actor_lr=1e-2)
        learner = Learner(c, dims, seed=5)
        for step in range(20):
            learner.update(_batch(c, 32, step))
        with torch.no_grad():
            pre = learner.actor(inputs((16,), 99)["obs"])
        return share_prior_loss(dims, pre).mean().item()

    assert logits_after(100.0) < 0.1 * logits_after(0.0)


def test_link_prior_reaches_the_policy_decoding():
    cfg = get_config("han-matd3", preset="uavopt-v3")
    layout = layout_of(SC.n_uav, SC.n_mt, cfg)
    assert (layout.link_prior, layout.local_score, layout.flight) == (1.5, -1.0, "kmeans")
    st = uavopt.reset(SC, np.random.default_rng(4))
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    dec = decode_actions(SC, st, np.zeros((SC.n_uav, layout.dim)), ch, layout)
    np.testing.assert_array_equal(dec.offload, uavopt.policies.best_sinr_offload(SC, st))


def test_flight_reach_reaches_the_policy_decoding_and_is_checked():
    cfg = get_config("han-matd3", preset="uavopt-v4", flight_reach=0.2)
    assert layout_of(SC.n_uav, SC.n_mt, cfg).flight_reach == 0.2
    assert layout_of(SC.n_uav, SC.n_mt, get_config("han-matd3")).flight_reach == 1.0
    with pytest.raises(ConfigError, match="flight_reach must lie in"):
        get_config("han-matd3", preset="uavopt-v4", flight_reach=1.5)
    with pytest.raises(ConfigError, match="flight_reach needs"):
        get_config("han-matd3", preset="uavopt-v1", flight_reach=0.5)  # waypoint


def test_local_score_makes_serving_the_default_and_the_prior_pulls_to_kmeans_flight():
    from rl.nets import FLIGHT_PRIOR, flight_prior_loss

    cfg = tiny("han-matd3", flight="voronoi", local_score=-0.9)
    dims = dims_of(SC, cfg)
    layout = layout_of(SC.n_uav, SC.n_mt, cfg)
    assert layout.local_score == -0.9
    st = uavopt.reset(SC, np.random.default_rng(0))
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    raw = np.full((SC.n_uav, layout.dim), -0.5)  # every score -0.5, all shares equal
    covered = ch.cover.any(0)
    dec = decode_actions(SC, st, raw, ch, layout)
    assert (dec.offload[covered] >= 0).all()  # -0.5 beats -0.9: served
    lay0 = layout_of(SC.n_uav, SC.n_mt, tiny("han-matd3", flight="voronoi"))
    assert (decode_actions(SC, st, raw, ch, lay0).offload == -1).all()  # 0 is not beaten
    # the prior's loss is 0 at a0 and grows away from it, per transition
    pre = torch.zeros(2, SC.n_uav, dims.act_dim)
    pre[0, :, :3] = torch.atanh(torch.tensor(FLIGHT_PRIOR).clamp(-0.999999, 0.999999))
    loss = flight_prior_loss(cfg, pre)
    assert loss[0].item() == pytest.approx(0.0, abs=1e-5)
    assert loss[1].item() == pytest.approx(1.0)  # tanh(0) = 0: (0 - (-1))² on the altitude


# -- networks ----------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("batch", [(), (2,), (3, 2)])
def test_output_shapes_over_batch_shapes(name, batch):
    cfg = tiny(name)
    dims = dims_of(SC, cfg)
    x = inputs(batch)
    actor, critic = Actor(cfg, dims), Critic(cfg, dims)
    pre = actor(x["obs"])
    width = dims.act_dim * (2 if cfg.update == "sac" else 1)
    assert pre.shape == (*batch, SC.n_uav, width)
    for mode in ("exec", "explore", "train", "target"):
        a, logp = squash(cfg, dims, pre, mode, torch.Generator().manual_seed(0))
        assert a.shape == (*batch, SC.n_uav, dims.act_dim)
        assert float(a.detach().abs().max()) <= 1.0
        if cfg.update == "sac" and mode != "exec":
            assert logp.shape == (*batch, SC.n_uav)
    assert dims.to_env(a).shape == (*batch, SC.n_uav, dims.env_dim)
    q = critic(x, a)
    assert q.shape == (*batch, 2 if cfg.twin else 1)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("share", [False, True])
def test_actor_of_agent_i_ignores_other_agents_observations(name, share):
    cfg = tiny(name, share_params=share)
    actor = Actor(cfg, dims_of(SC, cfg))
    obs = inputs((4,))["obs"]
    base = actor(obs)
    for j in range(SC.n_uav):
        other = obs.clone()
        other[:, j] = inputs((4,), seed=9)["obs"][:, j]
        out = actor(other)
        for i in range(SC.n_uav):
            if i == j:
                assert not torch.allclose(out[:, i], base[:, i])  # its own obs matters
            else:
                assert torch.equal(out[:, i], base[:, i])


@pytest.mark.parametrize("name", NAMES)
def test_gradients_of_the_relaxed_path_reach_every_actor_parameter(name):
    cfg = tiny(name)
    dims = dims_of(SC, cfg)
    actor, critic = Actor(cfg, dims), Critic(cfg, dims)
    x = inputs((8,))
    a, _ = squash(cfg, dims, actor(x["obs"]), "train", torch.Generator().manual_seed(1))
    critic(x, a).sum().backward()
    for pname, p in actor.named_parameters():
        assert p.grad is not None and float(p.grad.abs().sum()) > 0, pname
    # the migration logits (relaxed by gumbel-softmax) carry gradient
    last = actor.head.weights[-1].grad
    mig = slice(3 + SC.n_mt, 3 + SC.n_mt + SC.n_mt * SC.n_uav)
    assert float(last[..., mig].abs().sum()) > 0


def test_actor_actions_drive_the_environments_relaxed_decision():
    """The actor's actions are valid raw actions of uavopt's own relaxed path, and its
    gradients flow back through it to the actor."""
    cfg = tiny("han-matd3")
    dims = dims_of(SC, cfg)
    actor = Actor(cfg, dims).double()
    st = uavopt.reset(SC, np.random.default_rng(3), (2,), device="cpu")
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    obs = observe(SC, st, ch, torch.zeros_like(st.uav_pos))
    a, _ = squash(cfg, dims, actor(obs), "train", torch.Generator().manual_seed(0))
    rel = relaxed_actions(SC, st, dims.to_env(a), ch, tau=0.5)
    (rel.execute.sum() + rel.cpu.sum() / SC.f_uav + rel.speed.sum()).backward()
    grads = [p.grad for p in actor.parameters()]
    assert all(g is not None for g in grads) and sum(float(g.abs().sum()) for g in grads) > 0


def test_exec_mode_is_deterministic_and_one_hot_in_migration():
    cfg = tiny("han-matd3")
    dims = dims_of(SC, cfg)
    pre = Actor(cfg, dims)(inputs((5,))["obs"])
    a1, _ = squash(cfg, dims, pre, "exec", torch.Generator().manual_seed(0))
    a2, _ = squash(cfg, dims, pre, "exec", torch.Generator().manual_seed(1))
    assert torch.equal(a1, a2)
    mig = a1[..., 3 + SC.n_mt : 3 + SC.n_mt + SC.n_mt * SC.n_uav].unflatten(-1, (SC.n_mt, -1))
    assert torch.equal((mig > 0).sum(-1), torch.ones_like(mig[..., 0], dtype=torch.long))


# -- HAN ---------------------------------------------------------------------


def _reference_han(enc: HANEncoder, nb: Neighbourhood) -> tuple[torch.Tensor, torch.Tensor]:
    """The textbook equations, one target and one meta-path at a time (full variant)."""
    b, t = nb.self_x.shape[:2]
    out = torch.zeros(b, t, enc.dim)
    betas = torch.zeros(b, 2)
    for i in range(b):
        zs = []
        for path, proj, x, e, mask in (
            ("uu", enc.proj_uav, nb.uav_x, nb.uav_e, nb.uav_mask),
            ("mu", enc.proj_mt, nb.mt_x, nb.mt_e, nb.mt_mask),
        ):
            att = enc.paths[path]
            z_path = []
            for k in range(t):
                hi = enc.proj_self(nb.self_x[i, k])
                heads = []
                for hh in range(att.heads):
                    sl = slice(hh * att.dh, (hh + 1) * att.dh)
                    scores, vals = [], []
                    for j in range(x.shape[1]):
                        if not mask[i, k, j]:
                            continue
                        hj = proj(x[i, j])
                        gj = att.edge(e[i, k, j])
                        s = (
                            att.a_src[hh] @ hi[sl]
                            + att.a_dst[hh] @ hj[sl]
                            + att.a_edge[hh] @ gj[sl]
                        )
                        scores.append(torch.nn.functional.leaky_relu(s, 0.2))
                        vals.append(hj[sl] + gj[sl])
                    scores.append(
                        torch.nn.functional.leaky_relu(
                            att.a_src[hh] @ hi[sl] + att.a_dst[hh] @ hi[sl], 0.2
                        )
                    )
                    vals.append(hi[sl])
                    w = torch.softmax(torch.stack(scores), 0)
                    heads.append((w[:, None] * torch.stack(vals)).sum(0))
                z_path.append(torch.nn.functional.elu(torch.cat(heads)))
            zs.append(torch.stack(z_path))
        zs = torch.stack(zs)  # (P, T, D)
        w = torch.stack([(torch.tanh(enc.sem(zs[p])) @ enc.q).mean() for p in range(2)])
        beta = torch.softmax(w, 0)
        betas[i] = beta
        for k in range(t):
            out[i, k] = beta[0] * zs[0, k] + beta[1] * zs[1, k] + enc.proj_self(nb.self_x[i, k])
    return out, betas


def test_han_equals_a_loop_over_the_textbook_equations():
    torch.manual_seed(0)
    enc = HANEncoder(8, 8, 3, 5, 5, dim=8, heads=2)
    x = inputs((3,))
    graph = HeteroGraph(*(x[k] for k in GRAPH_FIELDS))
    nb = global_neighbourhood(graph)
    fast, att = enc(nb, return_attention=True)
    ref, beta = _reference_han(enc, nb)
    torch.testing.assert_close(fast, ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(att["semantic"], beta, atol=1e-6, rtol=1e-6)


def _old_node_attention(att, h_self, x_nb, proj, e, mask):
    """rl.han's previous per-meta-path node attention (before the batched rewrite),
    kept as the reference of the fast path: same parameters, one path at a time."""
    h, dh = att.heads, att.dh
    w = proj.weight.view(h, dh, -1)
    b = proj.bias.view(h, dh)
    w_e = att.edge.weight.view(h, dh, -1)
    hs = h_self.unflatten(-1, (h, dh))
    s_src = (hs * att.a_src).sum(-1)
    wd = torch.einsum("hdf,hd->fh", w, att.a_dst)
    s_dst = x_nb @ wd + (b * att.a_dst).sum(-1)
    s_edge = e @ torch.einsum("hde,hd->eh", w_e, att.a_edge)
    s_nb = s_src.unsqueeze(-2) + s_dst.unsqueeze(-3) + s_edge
    s_self = s_src + (hs * att.a_dst).sum(-1)
    s = torch.cat([s_nb, s_self.unsqueeze(-2)], dim=-2)
    keep = torch.cat([mask, torch.ones_like(mask[..., :1])], dim=-1).unsqueeze(-1)
    s = torch.nn.functional.leaky_relu(s, 0.2).masked_fill(~keep, float("-inf"))
    alpha = torch.softmax(s, dim=-2)
    a_nb, a_self = alpha[..., :-1, :], alpha[..., -1, :]
    at = a_nb.transpose(-1, -2)
    x_bar = (at.flatten(-3, -2) @ x_nb).unflatten(-2, at.shape[-3:-1])
    e_bar = at @ e
    z = (
        torch.einsum("...hf,hdf->...hd", x_bar, w)
        + a_nb.sum(-2).unsqueeze(-1) * b
        + torch.einsum("...he,hde->...hd", e_bar, w_e)
        + a_self.unsqueeze(-1) * hs
    )
    return torch.nn.functional.elu(z.flatten(-2)), alpha


def _old_han(enc: HANEncoder, nb: Neighbourhood):
    """rl.han.HANEncoder.forward before the batched rewrite (every variant): the
    embeddings and the attention dict."""
    pad = HANEncoder._pad
    if enc.variant == "no-het":
        w, ew = enc.node_width, enc.edge_width
        h_self = enc.proj(pad(nb.self_x, w))
        x_nb = torch.cat([pad(nb.uav_x, w), pad(nb.mt_x, w)], dim=-2)
        e = torch.cat([pad(nb.uav_e, ew), pad(nb.mt_e, ew)], dim=-2)
        mask = torch.cat([nb.uav_mask, nb.mt_mask], dim=-1)
        z, alpha = _old_node_attention(enc.paths["all"], h_self, x_nb, enc.proj, e, mask)
        beta = torch.ones(*z.shape[:-2], 1)
        return z + h_self, {"node": {"all": alpha}, "semantic": beta}
    h_self = enc.proj_self(nb.self_x)
    z_uu, a_uu = _old_node_attention(
        enc.paths["uu"], h_self, nb.uav_x, enc.proj_uav, nb.uav_e, nb.uav_mask
    )
    z_mu, a_mu = _old_node_attention(
        enc.paths["mu"], h_self, nb.mt_x, enc.proj_mt, nb.mt_e, nb.mt_mask
    )
    zs = torch.stack([z_uu, z_mu], dim=-2)
    if enc.variant == "full":
        beta = torch.softmax((torch.tanh(enc.sem(zs)) * enc.q).sum(-1).mean(-2), dim=-1)
    else:
        beta = torch.full((*zs.shape[:-3], 2), 0.5)
    z = (beta.unsqueeze(-2).unsqueeze(-1) * zs).sum(-2)
    return z + h_self, {"node": {"uu": a_uu, "mu": a_mu}, "semantic": beta}


def _random_masks(nb: Neighbourhood, seed: int) -> Neighbourhood:
    """``nb`` with random adjacency (some targets with no neighbour at all)."""
    g = torch.Generator().manual_seed(seed)
    uu = torch.rand(nb.uav_mask.shape, generator=g) < 0.5
    mu = torch.rand(nb.mt_mask.shape, generator=g) < 0.3
    uu[..., 0, :] = False
    mu[..., 0, :] = False
    return nb._replace(uav_mask=uu, mt_mask=mu)


@pytest.mark.parametrize("variant", ["full", "no-fusion", "no-het"])
@pytest.mark.parametrize("graph", ["global", "local"])
@pytest.mark.parametrize("dim, heads", [(16, 4), (64, 4), (12, 3)])
def test_batched_han_equals_the_per_path_implementation(variant, graph, dim, heads):
    """The batched encoder (every meta-path and head at once) gives the outputs,
    attention weights and parameter gradients of the previous per-path code."""
    torch.manual_seed(1)
    x = inputs((5,), seed=2)
    if graph == "global":
        enc = HANEncoder(8, 8, 3, 5, 5, dim=dim, heads=heads, variant=variant)
        nb = global_neighbourhood(HeteroGraph(*(x[k] for k in GRAPH_FIELDS)))
    else:
        enc = HANEncoder(8, 1, 1, 3, 5, dim=dim, heads=heads, variant=variant)
        nb = local_neighbourhood(x["obs"], SC.n_uav, SC.n_mt)
    for case in (nb, _random_masks(nb, 3)):
        out, att = enc(case, return_attention=True)
        ref, ref_att = _old_han(enc, case)
        torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
        assert att["node"].keys() == ref_att["node"].keys()
        for k in ref_att["node"]:
            torch.testing.assert_close(att["node"][k], ref_att["node"][k], atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(att["semantic"], ref_att["semantic"], atol=1e-6, rtol=1e-5)
        # the packed input gives the same, and so do the gradients
        torch.testing.assert_close(enc(enc.pack(case)), out, atol=0, rtol=0)
        w = torch.randn(out.shape, generator=torch.Generator().manual_seed(4))
        names, params = zip(*enc.named_parameters(), strict=True)
        g_new = torch.autograd.grad((out * w).sum(), params, allow_unused=True)
        g_ref = torch.autograd.grad((ref * w).sum(), params, allow_unused=True)
        for name, a, b in zip(names, g_new, g_ref, strict=True):
            if b is None:
                assert a is None or float(a.abs().max()) == 0, name
                continue
            tol = 1e-5 * (1 + float(b.abs().max()))
            torch.testing.assert_close(a, b, atol=tol, rtol=1e-4, msg=name)


def _previous_row_matrices(enc: HANEncoder, c: int):
    """HANEncoder._row_matrices before its op count was cut (einsum with an identity)."""
    h, dh, d = enc.heads, enc.dh, enc.dim
    ms, a_e, a_dst, a_src = [], [], [], []
    for (proj, att), (f, e) in zip(enc._path_params(), enc._widths, strict=True):
        rows = [proj.weight.t(), att.edge.weight.t(), proj.bias.unsqueeze(0)]
        if c > f + e + 1:
            rows.append(proj.weight.new_zeros(c - f - e - 1, d))
        ms.append(torch.cat(rows, dim=0))
        a_e.append(att.a_edge)
        a_dst.append(att.a_dst)
        a_src.append(att.a_src)
    m = torch.stack(ms).unflatten(-1, (h, dh))
    dst = torch.stack(a_dst)
    edge = torch.zeros(len(ms), c, 1, 1, dtype=torch.bool)
    for p, (f, e) in enumerate(enc._widths):
        edge[p, f : f + e] = True
    a_row = torch.where(edge, torch.stack(a_e)[:, None], dst[:, None])
    s = (m * a_row).sum(-1)
    src = torch.stack(a_src)
    eye = torch.eye(h)
    a = torch.einsum("jphd,hg->gdjph", torch.stack([src, src + dst]), eye)
    m = torch.einsum("pchd,hg->phcgd", m, eye).reshape(len(ms), h * c, d)
    return m, s, a.reshape(d, -1)


def _previous_han(enc: HANEncoder, nb: Neighbourhood) -> torch.Tensor:
    """HANEncoder.forward ("full") before this change: the previous row matrices,
    LeakyReLU then the mask bias out of place, tanh out of place."""
    pk = enc.pack(nb)
    n_p, b, t, k, c = pk.u.shape
    h, dh, d = enc.heads, enc.dh, enc.dim
    m, s_row, a_src = _previous_row_matrices(enc, c)
    h_self = enc._self_proj()(pk.self_x)
    s_tgt = (h_self @ a_src).unflatten(-1, (2, n_p, 1, h)).permute(2, 3, 4, 0, 1, 5)
    s_nb = torch.bmm(pk.u.view(n_p, -1, c), s_row).view(n_p, b, t, k, h).permute(0, 3, 1, 2, 4)
    s_src, s_self = s_tgt.unbind(0)
    scores = torch.cat([s_nb + s_src, s_self], dim=1)
    alpha = torch.softmax(torch.nn.functional.leaky_relu(scores, 0.2) + pk.bias, dim=1)
    a_nb, a_self = alpha.split([k, 1], dim=1)
    u_bar = torch.matmul(a_nb.permute(0, 2, 3, 4, 1), pk.u)
    a_self = a_self.squeeze(1).unsqueeze(-1) * h_self.unflatten(-1, (h, dh))
    z = torch.baddbmm(a_self.view(n_p, b * t, d), u_bar.view(n_p, b * t, h * c), m)
    z = torch.nn.functional.elu(z).view(n_p, b, t, d)
    w = (torch.tanh(enc.sem(z)) @ enc.q).mean(-1)
    ex = (w - w.detach().amax(0)).exp()
    beta = ex / ex.sum(0)
    return ((beta[:, :, None, None] * z).sum(0) + h_self).reshape(*pk.batch, t, d)


def test_han_is_bit_for_bit_the_previous_code():
    """The row matrices and the forward (with and without gradient, the latter with
    in-place shortcuts) reproduce the previous code exactly (only the number of
    operations changed), so a shipped policy's episodes, whose discrete decisions
    amplify any round-off, are unchanged."""
    pol = load_policy("han-matd3-calibrated-v1")
    cfg, dims, actor = pol.cfg, pol.dims, pol.actor
    critic = Critic(cfg, dims)
    x = inputs((7,), seed=4)
    with torch.no_grad():
        for enc in (actor.enc, critic.enc):
            for c in (enc._min_width, 16, 20):
                got, want = enc._row_matrices(c), _previous_row_matrices(enc, c)
                assert all(torch.equal(x1, x2) for x1, x2 in zip(got, want, strict=True))
        flat = x["obs"].reshape(-1, *x["obs"].shape[-2:])
        nb = local_neighbourhood(flat, SC.n_uav, SC.n_mt)
        ref = _previous_han(actor.enc, nb)
        assert torch.equal(actor.enc(nb), ref)
        pre = actor.head(ref.squeeze(-2)).reshape((*x["obs"].shape[:-1], -1))
        a, _ = squash(cfg, dims, pre, "exec")
        assert np.array_equal(pol.raw_actions(x["obs"].numpy()), dims.to_env(a).double().numpy())
        g = global_neighbourhood(HeteroGraph(*(x[k] for k in GRAPH_FIELDS)))
        assert torch.equal(critic.enc(g), _previous_han(critic.enc, g))
    # with gradient (no in-place shortcuts) too
    assert torch.equal(critic.enc(g), _previous_han(critic.enc, g))
    assert torch.equal(actor.enc(nb), _previous_han(actor.enc, nb))


def test_batched_han_keeps_the_batch_shape():
    enc = HANEncoder(8, 8, 3, 5, 5, dim=8, heads=2)
    x = inputs((3, 2))
    nb = global_neighbourhood(HeteroGraph(*(x[k] for k in GRAPH_FIELDS)))
    out, att = enc(nb, return_attention=True)
    ref, ref_att = _old_han(enc, nb)
    assert out.shape == (3, 2, SC.n_uav, 8) and att["semantic"].shape == (3, 2, 2)
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(att["node"]["mu"], ref_att["node"]["mu"])


def test_attention_weights_are_distributions_over_the_adjacency():
    enc = HANEncoder(8, 8, 3, 5, 5, dim=16, heads=4)
    x = inputs((4,))
    nb = global_neighbourhood(HeteroGraph(*(x[k] for k in GRAPH_FIELDS)))
    _, att = enc(nb, return_attention=True)
    a = att["node"]["mu"]  # (B, T, K+1, H)
    torch.testing.assert_close(a.sum(-2), torch.ones_like(a[..., 0, :]))
    assert torch.all(a[..., :-1, :][~nb.mt_mask] == 0)
    assert att["semantic"].shape == (4, 2)


def test_ablations_change_only_their_part():
    torch.manual_seed(0)
    full = HANEncoder(8, 8, 3, 5, 5, dim=16, heads=4, variant="full")
    nofu = HANEncoder(8, 8, 3, 5, 5, dim=16, heads=4, variant="no-fusion")
    nohet = HANEncoder(8, 8, 3, 5, 5, dim=16, heads=4, variant="no-het")
    names = lambda m: {n for n, _ in m.named_parameters()}  # noqa: E731
    assert names(full) - names(nofu) == {"sem.weight", "sem.bias", "q"}
    assert names(nofu) <= names(full)
    assert not any(n.startswith(("proj_mt", "proj_uav")) for n in names(nohet))
    assert set(dict(nohet.paths.named_children())) == {"all"}
    # with the shared weights copied, no-fusion is the full model with β = 1/2
    keys = set(nofu.state_dict())
    nofu.load_state_dict({k: v for k, v in full.state_dict().items() if k in keys})
    x = inputs((5,))
    nb = global_neighbourhood(HeteroGraph(*(x[k] for k in GRAPH_FIELDS)))
    out_f, att_f = full(nb, return_attention=True)
    out_n, att_n = nofu(nb, return_attention=True)
    torch.testing.assert_close(att_n["semantic"], torch.full((5, 2), 0.5))
    for p in ("uu", "mu"):
        torch.testing.assert_close(att_n["node"][p], att_f["node"][p])  # node level unchanged
    assert not torch.allclose(att_f["semantic"], att_n["semantic"])
    assert not torch.allclose(out_f, out_n)
    _, att_h = nohet(nb, return_attention=True)
    assert att_h["node"]["all"].shape[-2] == SC.n_uav + SC.n_mt + 1  # one relation over both


def test_local_neighbourhood_reads_only_the_agents_observation():
    obs = inputs((2,))["obs"]
    nb = local_neighbourhood(obs, SC.n_uav, SC.n_mt)
    assert nb.self_x.shape == (2, SC.n_uav, 1, 8)
    assert nb.mt_e.shape == (2, SC.n_uav, 1, SC.n_mt, 5)
    assert torch.equal(nb.mt_mask[:, :, 0], obs[..., 8 + 4 * (SC.n_uav - 1) :: 7] > 0.5)


# -- the update against its straightforward form ------------------------------


def _reference_update(lr: Learner, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """rl.learner.Learner.update before its speed-ups: the critics evaluated from
    the raw inputs every time (encoder included, with gradient) and one plain
    ``backward`` for the actor loss."""
    cfg, dims, gen = lr.cfg, lr.dims, lr.gen
    ci, nci = lr._critic_inputs(b, ""), lr._critic_inputs(b, "next_")
    alpha = lr.log_alpha.detach().exp()
    with torch.no_grad():
        if cfg.update == "sac":
            a2, logp2 = squash(cfg, dims, lr.actor(b["next_obs"]), "train", gen)
            q2 = lr.critic_t(nci, a2).amin(-1) - alpha * logp2.sum(-1)
        else:
            mode = "target" if cfg.update == "td3" else "train"
            a2, _ = squash(cfg, dims, lr.actor_t(b["next_obs"]), mode, gen)
            q2 = lr.critic_t(nci, a2)
            q2 = q2.amin(-1) if cfg.twin else q2[..., 0]
        y = b["reward"] + cfg.gamma * (1.0 - b["terminated"]) * q2
    q = lr.critic(ci, b["action"])
    critic_loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
    lr.critic_opt.zero_grad(set_to_none=True)
    critic_loss.backward()
    lr.critic_opt.step()
    lr.updates += 1
    out = {"critic_loss": critic_loss.detach(), "q": q.detach().mean()}
    if lr.updates % cfg.policy_delay:
        return out
    pre = lr.actor(b["obs"])
    a, logp = squash(cfg, dims, pre, "train", gen)
    qa = lr.critic(ci, a)
    if cfg.update == "sac":
        actor_loss = (alpha * logp.sum(-1) - qa.amin(-1)).mean()
        objective = qa.amin(-1) - alpha * logp.sum(-1)
    else:
        actor_loss = -qa[..., 0].mean()
        objective = qa[..., 0]
    if cfg.bc_weight > 0:  # TD3+BC, the BC term written out on the flagged rows
        w = cfg.bc_weight
        if cfg.bc_decay:
            w *= max(0.0, 1 - (lr.updates // cfg.policy_delay) / cfg.bc_decay)
        bc = torch.stack(
            [
                bc_loss(cfg, dims, pre[i : i + 1], b["expert"][i : i + 1], b["demo"][i : i + 1])
                for i in range(len(pre))
                if b["demo"][i] > 0
            ]
        ).mean()
        actor_loss = -objective.mean() / objective.detach().abs().mean() + w * bc
        out["bc_loss"] = bc.detach()
    lr.actor_opt.zero_grad(set_to_none=True)
    actor_loss.backward()
    lr.actor_opt.step()
    out["actor_loss"] = actor_loss.detach()
    if cfg.update == "sac" and cfg.learn_alpha:
        alpha_loss = -(lr.log_alpha * (logp.detach() + lr.target_entropy)).mean()
        lr.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        lr.alpha_opt.step()
        out["alpha"] = alpha.detach()
    with torch.no_grad():
        pairs = [(lr.critic_t, lr.critic)]
        if cfg.update != "sac":
            pairs.append((lr.actor_t, lr.actor))
        for tgt, src in pairs:
            torch._foreach_lerp_(list(tgt.parameters()), list(src.parameters()), cfg.tau)
    return out


def _batch(cfg: AlgoConfig, n: int, seed: int) -> dict[str, torch.Tensor]:
    dims = dims_of(SC, cfg)
    cur, nxt = inputs((n,), seed), inputs((n,), seed + 100)
    fields = ("obs", *(GRAPH_FIELDS if cfg.encoder == "han" else ()), "state")
    g = torch.Generator().manual_seed(seed)
    b = {k: cur[k] for k in fields} | {f"next_{k}": nxt[k] for k in fields}
    b["action"] = torch.rand((n, SC.n_uav, dims.act_dim), generator=g) * 2 - 1
    b["reward"] = torch.randn((n,), generator=g)
    b["terminated"] = (torch.rand((n,), generator=g) < 0.2).float()
    if cfg.demo is not None:
        b["demo"] = (torch.rand((n,), generator=g) < 0.5).float()
        b["expert"] = torch.rand((n, SC.n_uav, dims.act_dim), generator=g) * 2 - 1
    return b


@pytest.mark.parametrize("name", NAMES)
def test_update_equals_its_straightforward_form(name):
    """Learner.update (packed inputs, encoder without gradient in the actor step, Q1
    alone for TD3, gradients for the actor only, fused Adam) moves every network
    as the straightforward update with plain Adam does."""
    cfg = tiny(name, batch_size=32)
    dims = dims_of(SC, cfg)
    fast, ref = Learner(cfg, dims, seed=7), Learner(cfg, dims, seed=7)
    ref.actor_opt = torch.optim.Adam(ref.actor.parameters(), lr=cfg.actor_lr)
    ref.critic_opt = torch.optim.Adam(ref.critic.parameters(), lr=cfg.critic_lr)
    for step in range(4):
        b = _batch(cfg, 32, step)
        out, want = fast.update(b), _reference_update(ref, b)
        assert out.keys() == want.keys()
        for k in want:
            torch.testing.assert_close(out[k], want[k], atol=1e-5, rtol=1e-4)
    for net in ("actor", "critic", "actor_t", "critic_t"):
        a, r = getattr(fast, net).state_dict(), getattr(ref, net).state_dict()
        for k in r:
            torch.testing.assert_close(a[k], r[k], atol=1e-6, rtol=1e-5, msg=f"{net}.{k}")
    torch.testing.assert_close(fast.log_alpha, ref.log_alpha)
    assert torch.equal(fast.gen.get_state(), ref.gen.get_state())  # same noise draws


@pytest.mark.parametrize("name", ["han-matd3", "matd3"])
def test_critic_members_and_prepared_inputs(name):
    cfg = tiny(name)
    dims = dims_of(SC, cfg)
    critic = Critic(cfg, dims)
    x = inputs((6,))
    a = torch.rand((6, SC.n_uav, dims.act_dim)) * 2 - 1
    q = critic(x, a)
    emb = critic.embed(critic.prepare(x))
    torch.testing.assert_close(critic.value(emb, a), q, atol=0, rtol=0)
    torch.testing.assert_close(critic.value(emb, a, members=1), q[:, :1], atol=0, rtol=0)


@pytest.mark.parametrize("name", ["han-matd3", "maddpg", "masac"])
def test_critic_head_in_parts_equals_the_concatenated_input(name):
    """Critic.value (the first layer fed embedding and action separately, or only
    the first members) equals the ensemble MLP on the concatenated, expanded input
    (the previous code path), values and gradients."""
    cfg = tiny(name)
    dims = dims_of(SC, cfg)
    critic = Critic(cfg, dims)
    emb = critic.embed(critic.prepare(inputs((6,)))).detach().requires_grad_(True)
    a = (torch.rand((6, SC.n_uav, dims.act_dim)) * 2 - 1).requires_grad_(True)
    parts = [emb, a.flatten(-2)]
    if cfg.afterstate:  # the geometry after the move, between embedding and action
        parts.insert(1, afterstate_features(dims, emb[:, -dims.state_dim :], a))
    x = torch.cat(parts, dim=-1)
    ref = critic.head(x.unsqueeze(-2).expand(-1, critic.ensemble, -1)).squeeze(-1)
    q = critic.value(emb, a)
    torch.testing.assert_close(q, ref, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(critic.value(emb, a, members=1), ref[:, :1], atol=1e-6, rtol=1e-5)
    w = torch.randn(q.shape)
    params = [emb, a, *critic.head.parameters()]
    g = torch.autograd.grad((q * w).sum(), params)
    g_ref = torch.autograd.grad((ref * w).sum(), params)
    for x1, x2 in zip(g, g_ref, strict=True):
        torch.testing.assert_close(x1, x2, atol=1e-6, rtol=1e-5)
    with pytest.raises(ValueError, match="width"):
        critic.head.forward_shared([emb])


def test_written_out_softmax_equals_torch_softmax():
    from rl.nets import _softmax_last

    x = torch.randn(50, 10, 3) * 20
    torch.testing.assert_close(_softmax_last(x), torch.softmax(x, -1))
    x.requires_grad_(True)
    w = torch.randn(50, 10, 3)
    (ga,) = torch.autograd.grad((_softmax_last(x) * w).sum(), x)
    (gb,) = torch.autograd.grad((torch.softmax(x, -1) * w).sum(), x)
    torch.testing.assert_close(ga, gb)


def _old_squash_td3(cfg, dims, pre, mode, gen):
    """rl.nets.squash for TD3/DDPG before its op count was cut (2 σ - 1, log v -
    log1p(-v), division by the temperature even at 1)."""
    n, m = dims.n_uav, dims.n_mt
    sl_off, sl_mig = slice(3, 3 + m), slice(3 + m, 3 + m + m * n)

    def uniform(like):
        return torch.rand(like.shape, generator=gen, dtype=like.dtype).clamp(1e-6, 1 - 1e-6)

    u = pre
    cont = torch.tanh(u)
    if mode == "explore" and cfg.explore_noise > 0:
        noise = torch.randn(cont.shape, generator=gen, dtype=u.dtype)
        cont = (cont + cfg.explore_noise * noise).clamp(-1, 1)
    elif mode == "target" and cfg.target_noise > 0:
        noise = torch.randn(cont.shape, generator=gen, dtype=u.dtype)
        noise = (cfg.target_noise * noise).clamp(-cfg.noise_clip, cfg.noise_clip)
        cont = (cont + noise).clamp(-1, 1)
    z = u[..., sl_off]
    if mode != "exec":
        v = uniform(z)
        z = (z + torch.log(v) - torch.log1p(-v)) / cfg.gumbel_tau
    off = 2 * torch.sigmoid(z) - 1
    logits = u[..., sl_mig].unflatten(-1, (m, n))
    if mode == "exec":
        p = torch.nn.functional.one_hot(logits.argmax(-1), n).to(logits.dtype)
    else:
        g = -torch.log(-torch.log(uniform(logits)))
        if mode == "explore":
            p = torch.nn.functional.one_hot((logits + g).argmax(-1), n).to(logits.dtype)
        else:
            p = torch.softmax((logits + g) / cfg.gumbel_tau, -1)
    parts = [cont[..., :3], off, (2 * p - 1).flatten(-2)]
    if dims.act_dim > sl_mig.stop:
        parts.append(cont[..., sl_mig.stop :])
    return torch.cat(parts, dim=-1)


@pytest.mark.parametrize("name", ["han-matd3", "maddpg", "hybrid-han-matd3"])
@pytest.mark.parametrize("gumbel_tau", [1.0, 0.7])
def test_squash_equals_its_previous_form(name, gumbel_tau):
    """squash (logit, no division by a unit temperature, in place without gradient)
    draws the same noise and gives the same actions and gradients as before, in
    every mode; without gradient the same values bit for bit."""
    cfg = get_config(name, "paper", **TINY, gumbel_tau=gumbel_tau)  # the previous form's
    dims = dims_of(SC, cfg)
    pre = (torch.randn(5, SC.n_uav, dims.act_dim) * 3).requires_grad_(True)
    w = torch.randn(5, SC.n_uav, dims.act_dim)
    for mode in ("exec", "explore", "train", "target"):
        g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
        a, _ = squash(cfg, dims, pre, mode, g1)
        ref = _old_squash_td3(cfg, dims, pre, mode, g2)
        torch.testing.assert_close(a, ref, atol=1e-6, rtol=1e-5, msg=mode)
        assert torch.equal(g1.get_state(), g2.get_state())
        with torch.no_grad():  # the in-place path: the same values bit for bit
            g3 = torch.Generator().manual_seed(3)
            assert torch.equal(squash(cfg, dims, pre, mode, g3)[0], a.detach()), mode
            assert torch.equal(g3.get_state(), g1.get_state())
        if mode in ("train", "target"):
            (ga,) = torch.autograd.grad((a * w).sum(), pre)
            (gb,) = torch.autograd.grad((ref * w).sum(), pre)
            torch.testing.assert_close(ga, gb, atol=1e-5, rtol=1e-5, msg=mode)


def test_shipped_policy_acts_as_with_the_per_path_encoder():
    pol = load_policy("han-matd3-calibrated-v1")
    actor = pol.actor
    obs = inputs((16,), seed=5)["obs"]
    with torch.no_grad():
        pre = actor(obs)
        flat = obs.reshape(-1, *obs.shape[-2:])
        emb, _ = _old_han(actor.enc, local_neighbourhood(flat, SC.n_uav, SC.n_mt))
        ref = actor.head(emb.squeeze(-2)).reshape(pre.shape)
    torch.testing.assert_close(pre, ref, atol=1e-5, rtol=1e-5)
    a, _ = squash(pol.cfg, pol.dims, pre, "exec")
    b, _ = squash(pol.cfg, pol.dims, ref, "exec")
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


# -- training, resumption, seeding -------------------------------------------

TC = TrainConfig(
    steps=48,
    num_envs=4,
    warmup=16,
    eval_every=48,
    eval_seeds=(0,),
    eval_horizon=3,
    horizon=6,
    checkpoint_every=1000,
)


@pytest.mark.parametrize("name", NAMES)
def test_every_algorithm_trains_and_evaluates(name, tmp_path):
    cfg = tiny(name)
    res = train(cfg, SC, 0, TC, tmp_path / name, progress=False)
    assert res.updates == (48 - 16) // 4 + 1  # one per iteration from the warm-up on
    assert np.isfinite(list(res.final_eval.values())).all()
    pol = load_policy(res.policy)
    rows = evaluate_policy(SC, pol, [0], horizon=3)
    assert set(EPISODE_COLUMNS) <= set(rows[0])
    assert rows[0]["return"] == pytest.approx(res.final_eval["return"])


def test_tensorboard_events_hold_the_csv_numbers(tmp_path):
    pytest.importorskip("tensorboard")  # in the dev extra; CI has it
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tc = dataclasses.replace(TC, steps=64, eval_every=32, tensorboard=True)
    train(tiny("matd3"), SC, 0, tc, tmp_path / "run", progress=False)
    acc = EventAccumulator(str(tmp_path / "run" / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {f"eval/{k}" for k in ("return", "latency", "energy", "similarity")} <= tags
    assert "train/return" in tags and "train/critic_loss" in tags
    rows = list(csv.DictReader(open(tmp_path / "run" / "eval.csv")))
    events = acc.Scalars("eval/return")
    assert [e.step for e in events] == [int(r["env_steps"]) for r in rows]
    np.testing.assert_allclose(
        [e.value for e in events], [float(r["return"]) for r in rows], rtol=1e-6
    )


def test_tensorboard_flag_without_the_package_is_an_error(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_tb(name, *args, **kwargs):
        if name.startswith("torch.utils.tensorboard"):
            raise ImportError("no tensorboard")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tb)
    tc = dataclasses.replace(TC, tensorboard=True)
    with pytest.raises(ValueError, match=r"pip install -e '\.\[tensorboard\]'"):
        train(tiny("matd3"), SC, 0, tc, tmp_path / "run", progress=False)


def _actor_state(path):
    return torch.load(path, weights_only=True)["actor"]


@pytest.mark.parametrize("n_step", [1, 3])
def test_resumed_run_matches_an_uninterrupted_one(tmp_path, n_step):
    cfg = dataclasses.replace(tiny("han-matd3"), n_step=n_step)
    tc = dataclasses.replace(TC, steps=64, eval_every=32)
    full = train(cfg, SC, 5, tc, tmp_path / "a", progress=False)
    train(cfg, SC, 5, tc, tmp_path / "b", progress=False, stop_after=28)
    resumed = train(cfg, SC, 5, tc, tmp_path / "b", progress=False)
    a, b = _actor_state(full.policy), _actor_state(resumed.policy)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (tmp_path / "a" / "eval.csv").read_text().count("\n") == 3
    strip = lambda p: [r[4:] for r in csv.reader(open(p))]  # noqa: E731  (wall time differs)
    assert strip(tmp_path / "a" / "eval.csv") == strip(tmp_path / "b" / "eval.csv")
    ca = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    cb = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)
    assert all(
        torch.equal(ca["buffer"]["data"][k], cb["buffer"]["data"][k]) for k in ca["buffer"]["data"]
    )
    # a different run refuses the checkpoint
    with pytest.raises(ValueError, match="another run"):
        train(cfg, SC, 6, tc, tmp_path / "b", progress=False)


def test_seeds_reproduce_and_differ(tmp_path):
    cfg = tiny("matd3")
    r1 = train(cfg, SC, 1, TC, tmp_path / "1", progress=False)
    r2 = train(cfg, SC, 1, TC, tmp_path / "2", progress=False, resume=False)
    r3 = train(cfg, SC, 2, TC, tmp_path / "3", progress=False)
    a, b, c = (_actor_state(r.policy) for r in (r1, r2, r3))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)
    state = torch.random.get_rng_state()
    Learner(cfg, dims_of(SC, cfg), seed=3)
    assert torch.equal(state, torch.random.get_rng_state())  # no global seeding


@pytest.mark.parametrize("name", ["han-matd3", "hybrid-han-matd3"])
def test_policy_wrapper_sees_what_the_environment_shows(name):
    """Slot rewards of run_episode(policy) equal those of the batched environment
    stepped with the same actor on the environment's own observations."""
    cfg = tiny(name)
    dims = dims_of(SC, cfg)
    learner = Learner(cfg, dims, seed=4)
    pol = LearnedPolicy(learner.actor, cfg, dims)
    ep = run_episode(SC, pol, seed=11, horizon=5, record=True)
    from rl.train import make_env

    env = make_env(SC, cfg, None, 11, None)
    out = env.reset()
    rewards = []
    for _ in range(5):
        out, r, *_ = env.step(pol.raw_actions(out.obs))
        rewards.append(float(r[0]))
    np.testing.assert_allclose([s["reward"] for s in ep.slots], rewards, rtol=1e-12)


# -- CLI ---------------------------------------------------------------------


def _main(argv):
    from uavopt.cli import main

    main(argv)


def test_cli_train_and_evaluate_share_the_simulate_columns(tmp_path, capsys):
    flags = "--steps 32 --num-envs 4 --warmup 8 --batch-size 8 --eval-every 32 --eval-seeds 0"
    _main(
        [
            "train",
            "--algo",
            "maddpg",
            *flags.split(),
            "--eval-horizon",
            "2",
            "--quiet",
            "--out",
            str(tmp_path / "runs"),
        ]
    )
    # an overridden field (--batch-size) names the folder: never the preset's own
    run = tmp_path / "runs" / "maddpg_uavopt-v1+batch_size=8_calibrated-v1_seed0"
    assert (run / "policy.pt").exists() and (run / "eval.csv").exists()
    assert (run / "best.pt").exists()
    assert load_policy(run / "best.pt").meta["selected"]["eval_seeds"] == [0]
    ev, sim = str(tmp_path / "ev"), str(tmp_path / "sim")
    _main(["evaluate", "--policy", str(run), *"--seeds 0-1 --horizon 2".split(), "--out", ev])
    _main(["simulate", *"--policy greedy --seeds 0 --horizon 2 --quiet".split(), "--out", sim])
    head = lambda p: next(csv.reader(open(p)))  # noqa: E731
    (learned_csv,) = (tmp_path / "ev").glob(f"calibrated-v1_{run.name}_*.csv")
    (greedy_csv,) = (tmp_path / "sim").glob("calibrated-v1_greedy_*.csv")
    assert head(learned_csv) == head(greedy_csv)
    assert "latency" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["train", "--steps", "0"], "--steps"),
        (["train", "--device", "tpu"], "--device"),
        (["train", "--eval-seeds", "x"], "--eval-seeds"),
        (["train", "--algo-set", "gamma=x"], "--algo-set"),
        (["train", "--algo-set", "gama=0.9"], "--algo-set"),
        (["evaluate", "--policy", "no-such-policy"], "--policy"),
        (["evaluate", "--policy", "greedy", "--seeds", "3-1"], "--seeds"),
    ],
)
def test_cli_bad_input_is_a_one_line_error(argv, flag, capsys):
    with pytest.raises(SystemExit) as exc:
        _main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert flag in err and "\n" not in err


def test_shipped_policy_loads_and_runs():
    names = shipped_policies()
    assert "han-matd3-calibrated-v1" in names
    pol = load_policy("han-matd3-calibrated-v1")
    assert pol.cfg.name == "han-matd3" and "command" in pol.meta
    rows = evaluate_policy(SC, pol, [0], horizon=2)
    assert np.isfinite(rows[0]["return"])


def test_the_benchmarks_attention_free_bound_replaces_the_attention_of_every_encoder():
    """benchmarks/rl_update_bounds.py's "no attention" learner: each HAN encoder
    returns other embeddings than the real one (its attention is gone, so the bound
    measures an update without it), yet the update runs with the real shapes."""
    from benchmarks.rl_update_bounds import without_attention

    cfg = tiny("han-matd3")
    dims = dims_of(SC, cfg)
    real, bound = Learner(cfg, dims, seed=0), without_attention(Learner(cfg, dims, seed=0))
    x = inputs((4,))
    for net in ("actor", "actor_t", "critic", "critic_t"):
        a, b = getattr(real, net).enc, getattr(bound, net).enc
        nb = (
            local_neighbourhood(x["obs"], dims.n_uav, dims.n_mt)
            if "actor" in net
            else global_neighbourhood(HeteroGraph(*(x[k] for k in GRAPH_FIELDS)))
        )
        za, zb = a(nb), b(nb)
        assert za.shape == zb.shape
        assert not torch.allclose(za, zb), net
    batch = {**x, **{f"next_{k}": v for k, v in x.items()}}
    batch.update(
        action=torch.zeros(4, dims.n_uav, dims.act_dim),
        reward=torch.zeros(4),
        terminated=torch.zeros(4),
    )
    for _ in range(2):
        out = bound.update(batch)
    assert torch.isfinite(out["critic_loss"]) and torch.isfinite(out["actor_loss"])


def _hover_states(rng, batch):
    """Random reset states ``(batch,)``, their channel and global state (velocity 0)."""
    st = uavopt.reset(SC, rng, (batch,))
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    return st, ch, global_state(SC, st, ch, np.zeros_like(st.uav_pos))


@pytest.mark.parametrize("flight", ["waypoint", "centroid", "voronoi"])
def test_afterstate_features_are_the_environments_next_geometry(flight):
    cfg = tiny("matd3", flight=flight, afterstate=True)
    dims = dims_of(SC, cfg)
    rng = np.random.default_rng(3)
    st, ch, state = _hover_states(rng, 16)
    raw = rng.uniform(-1, 1, (16, SC.n_uav, dims.act_dim))
    raw[:4, :, :3] = rng.uniform(-0.05, 0.05, (4, SC.n_uav, 3))  # near targets too
    feats = afterstate_features(
        dims, torch.as_tensor(state), torch.as_tensor(raw, dtype=torch.float64)
    ).numpy()
    dec = decode_actions(
        SC, st, dims.to_env(torch.as_tensor(raw)).numpy(), ch, layout_of(3, 10, cfg)
    )
    nxt = uavopt.mobility.fly(SC, st.uav_pos, dec.speed, dec.heading, dec.pitch)
    n, m = SC.n_uav, SC.n_mt
    lo = np.array([0.0, 0.0, SC.z_min])
    span = np.array([SC.area_side, SC.area_side, SC.z_max - SC.z_min])
    np.testing.assert_allclose(feats[:, : 3 * n].reshape(16, n, 3), (nxt - lo) / span, atol=1e-9)
    rel = nxt[:, :, None] - st.mt_pos[:, None]
    d = np.linalg.norm(rel, axis=-1)
    np.testing.assert_allclose(feats[:, 3 * n : 3 * n + n * m].reshape(16, n, m), d / SC.r_u2m)
    np.testing.assert_allclose(feats[:, 3 * n + n * m :].reshape(16, n, m), rel[..., 2] / d)
    # the critic's value reaches the flight entries of the action
    critic = Critic(cfg, dims)
    a = torch.as_tensor(raw, dtype=torch.float32).requires_grad_(True)
    critic({"state": torch.as_tensor(state, dtype=torch.float32)}, a).sum().backward()
    assert (a.grad[..., :3] != 0).any()
    with pytest.raises(ConfigError, match="afterstate"):
        tiny("matd3", flight="velocity", afterstate=True)


@pytest.mark.parametrize(
    "name", ["han-matd3-uavopt-v1", "taught-han-matd3-uavopt-v1", "han-matd3-uavopt-v3"]
)
def test_shipped_preset_policies_reproduce_their_recorded_test_episode(name):
    import json
    from importlib import resources

    record = json.loads((resources.files("rl") / "policies" / f"{name}.json").read_text())
    pol = load_policy(name)
    preset = name.rsplit("-", 2)[-2] + "-" + name.rsplit("-", 1)[-1]  # uavopt-vN
    assert pol.cfg.preset == preset and record["preset"] == preset
    ep = record["test"]["episodes"][0]
    row = evaluate_policy(SC, pol, [ep["seed"]])[0]
    assert row["return"] == pytest.approx(ep["return"], rel=1e-9)
    assert row["similarity"] == pytest.approx(ep["similarity"], rel=1e-9)


def test_n_step_window_sums_discounted_rewards_and_flushes_at_the_episode_end():
    from rl.train import NStepWindow

    g = 0.5
    w = NStepWindow(3, g)
    rewards = [[1.0, 10.0], [2.0, 20.0], [4.0, 40.0], [8.0, 80.0]]
    term = [[0.0, 0.0], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0]]
    out = []
    for t, (r, d) in enumerate(zip(rewards, term, strict=True)):
        trans = {
            "obs": torch.full((2, 1), float(t)),
            "next_obs": torch.full((2, 1), float(t + 1)),
            "action": torch.full((2, 1), float(t)),
            "reward": torch.tensor(r),
            "terminated": torch.tensor(d),
        }
        out += [(t, x) for x in w.push(trans, end=t == 3)]
    # one transition when 3 are held, then all 3 held ones at the end
    assert [t for t, _ in out] == [2, 3, 3, 3]
    first = out[0][1]
    assert first["obs"][:, 0].tolist() == [0.0, 0.0]
    assert first["next_obs"][:, 0].tolist() == [3.0, 3.0]
    # env 0: 1 + .5 * 2 + .25 * 4; env 1 terminates at its second slot
    assert first["reward"].tolist() == [3.0, 20.0]
    assert first["discount"].tolist() == [g**3, 0.0]
    assert first["terminated"].tolist() == [0.0, 1.0]
    tail = [x for _, x in out[1:]]
    assert [x["obs"][0, 0].item() for x in tail] == [1.0, 2.0, 3.0]
    assert all(x["next_obs"][0, 0].item() == 4.0 for x in tail)
    assert [x["reward"][0].item() for x in tail] == [2 + 2 + 2, 4 + 4, 8]
    assert [x["discount"][0].item() for x in tail] == [g**3, g**2, g]
    assert not w.held


def test_a_checkpoint_older_than_a_field_resumes_under_its_default(tmp_path):
    cfg = tiny("matd3")
    tc = dataclasses.replace(TC, steps=64, eval_every=32)
    train(cfg, SC, 5, tc, tmp_path / "a", progress=False, stop_after=28)
    ckpt = tmp_path / "a" / "checkpoint.pt"
    s = torch.load(ckpt, weights_only=False)
    del s["identity"]["algo"]["n_step"]  # as written before the field existed
    torch.save(s, ckpt)
    train(cfg, SC, 5, tc, tmp_path / "a", progress=False)
    torch.save(s, ckpt)
    with pytest.raises(ValueError, match="another run"):
        train(dataclasses.replace(cfg, n_step=2), SC, 5, tc, tmp_path / "a", progress=False)


@pytest.mark.parametrize("local_score", [0.0, -1.0])
def test_decision_features_argmax_is_the_executed_offloading(local_score):
    from rl.nets import decision_dim, decision_features

    cfg = tiny("matd3", decision_features=True, local_score=local_score)
    dims = dims_of(SC, cfg)
    rng = np.random.default_rng(11)
    st, ch, state = _hover_states(rng, 32)
    raw = rng.uniform(-1, 1, (32, SC.n_uav, dims.act_dim))
    a = torch.as_tensor(raw, dtype=torch.float32).requires_grad_(True)
    feats = decision_features(cfg, dims, torch.as_tensor(state, dtype=torch.float32), a)
    n, m = SC.n_uav, SC.n_mt
    assert feats.shape == (32, decision_dim(dims))
    p = feats[:, : n * m].reshape(32, n, m).detach().numpy()
    dec = decode_actions(
        SC, st, dims.to_env(torch.as_tensor(raw)).numpy(), ch, layout_of(n, m, cfg)
    )
    # the executed assignment itself: one-hot over the UAVs, none for a local MT
    assert set(np.unique(p)) <= {0.0, 1.0}
    want = np.where(p.sum(1) == 0, -1, p.argmax(1))
    np.testing.assert_array_equal(want, dec.offload)
    assert (p[~ch.cover] == 0).all()
    feats[:, n * m :].sum().backward()  # served gains and loads reach the scores
    assert (a.grad[..., 3 : 3 + m] != 0).any()
    critic = Critic(cfg, dims)
    q = critic({"state": torch.as_tensor(state, dtype=torch.float32)}, a.detach())
    assert q.shape == (32, 2)
    with pytest.raises(ConfigError, match="decision_features"):
        tiny("han-matd3", decision_features=True, han_skip=False)


@pytest.mark.parametrize("n_step", [1, 2])
def test_reward_head_critic_fits_the_reward_and_is_q_of_its_parts(tmp_path, n_step):
    cfg = tiny("hybrid-han-matd3", flight="waypoint", afterstate=True, han_skip=True,
               reward_head=True, decision_features=True, n_step=n_step)  # fmt: skip
    dims = dims_of(SC, cfg)
    critic = Critic(cfg, dims)
    x = inputs((6,))
    a = torch.rand(6, SC.n_uav, dims.act_dim) * 2 - 1
    emb = critic.embed(critic.prepare(x))
    v, r_hat = critic.value_and_reward(emb, a)
    torch.testing.assert_close(critic.value(emb, a), r_hat + cfg.gamma * v)
    # V does not read the offloading scores; r̂ does
    a2 = a.clone()
    a2[..., 3 : 3 + SC.n_mt] = -a2[..., 3 : 3 + SC.n_mt]
    v2, r2 = critic.value_and_reward(emb, a2)
    torch.testing.assert_close(v2, v)
    assert not torch.allclose(r2, r_hat)
    res = train(cfg, SC, 0, TC, tmp_path / "run", progress=False)
    assert np.isfinite(list(res.final_eval.values())).all()
    with pytest.raises(ConfigError, match="reward_head needs afterstate"):
        tiny("matd3", reward_head=True, afterstate=False)
