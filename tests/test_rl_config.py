"""Learner configurations (rl/config.py): the registry, presets, priors and
their checks, warm-up actions, the taught variant's demonstrations. Everything is tiny."""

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
from rl.learner import Learner
from rl.nets import (
    bc_loss,
    keep_bias,
    layout_of,
    squash,
    warmup_actions,
)
from rl.train import dims_of, train
from tests.rl_common import NAMES, SC, TC, TINY, inputs, random_batch, tiny
from uavopt.channel import channel_state
from uavopt.env.actions import decode_actions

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
        "slot-han-matd3",
        "taught-han-matd3",
        "taught-slot-han-matd3",
    }
    c = ALGORITHMS["han-matd3"]
    assert (c.learning.actor_lr, c.learning.critic_lr, c.learning.gamma, c.learning.tau) == (
        1e-4,
        1e-3,
        0.99,
        0.005,
    )
    assert (c.learning.batch_size, c.learning.buffer_size, c.learning.policy_delay) == (
        256,
        1_000_000,
        2,
    )


@pytest.mark.parametrize(
    "name", ["han-matd3-no-het", "han-matd3-no-fusion", "hybrid-han-matd3", "slot-han-matd3"]
)
def test_variants_differ_from_the_full_model_only_in_their_field(name):
    full, var = ALGORITHMS["han-matd3"].to_dict(), ALGORITHMS[name].to_dict()
    diff = {k for k in full if full[k] != var[k]}
    hybrids = ("hybrid-han-matd3", "slot-han-matd3")
    want = {"name", "allocation"} if name in hybrids else {"name", "han_variant"}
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
            assert ours.get(k) == ALGORITHMS[name].get(k)
        # the registry's own choices survive the preset
        assert ours.update == ALGORITHMS[name].update
        assert ours.encoding.allocation == ALGORITHMS[name].encoding.allocation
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
    assert (cfg.encoding.flight, cfg.encoding.share_scale, cfg.encoding.keep_bias) == (
        "velocity",
        4.0,
        0.0,
    )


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
    want = math.exp(cfg.encoding.keep_bias) / (math.exp(cfg.encoding.keep_bias) + n - 1)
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
    lr.updates = 2 * cfg.learning.policy_delay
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
    assert blob["learner"]["cloned"] == cfg.demos.bc_pretrain
    assert np.isfinite(list(res.final_eval.values())).all()
    with pytest.raises(ConfigError, match="demonstrations"):
        get_config("matd3", bc_weight=1.0)


def test_demo_altitude_moves_the_demonstration_to_z_max_under_v6(tmp_path):
    """uavopt-v6's taught variants are shown kmeans-high (z_max), v5's kmeans (z_min):
    the labels the trainer stores are the encoding of that demonstrator's decision."""
    from rl.train import Trainer, demo_altitude, kmeans_demo

    v5 = get_config("taught-slot-han-matd3", "uavopt-v5")
    v6 = get_config("taught-slot-han-matd3", "uavopt-v6")
    assert (v5.demos.demo_altitude, v6.demos.demo_altitude) == (-1.0, 1.0)
    assert (demo_altitude(SC, v5), demo_altitude(SC, v6)) == (SC.z_min, SC.z_max)
    assert demo_altitude(SC, dataclasses.replace(v6, demo_altitude=0.0)) == pytest.approx(
        (SC.z_min + SC.z_max) / 2
    )
    st = uavopt.reset(SC, np.random.default_rng(3), (2,))
    high, target = kmeans_demo(SC, st, SC.z_max)
    np.testing.assert_array_equal(target[..., 2], SC.z_max)
    from uavopt.policies import kmeans_high

    ref = kmeans_high(SC, st)
    for f in ("offload", "speed", "heading", "pitch"):
        np.testing.assert_array_equal(getattr(high, f), getattr(ref, f))
    low = kmeans_demo(SC, st)[0]
    assert (high.pitch > low.pitch).all()  # climbs towards z_max, not down to z_min
    cfg = dataclasses.replace(v6, **TINY, demo_steps=8)
    tr = Trainer(cfg, SC, 0, TC, tmp_path / "run")
    tr.start(resume=False)
    _, expert, labelled = tr.act()
    assert labelled
    d, tgt = kmeans_demo(SC, tr.env.state, SC.z_max)
    want = tr.env.encode(d, tgt)[..., : tr.dims.act_dim]
    np.testing.assert_allclose(expert.numpy(), want, rtol=1e-6, atol=1e-6)
    with pytest.raises(ConfigError, match="demo_altitude must lie in"):
        get_config("taught-han-matd3", demo_altitude=2.0)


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
            learner.update(random_batch(c, 32, step))
        with torch.no_grad():
            pre = learner.actor(inputs((16,), 99)["obs"])
        return offload_prior_loss(dims, pre).mean().item()

    assert scores_after(100.0) < 0.1 * scores_after(0.0)


def test_share_prior_pulls_the_shares_to_equal_ones():
    from rl.nets import share_prior_loss

    with pytest.raises(ConfigError, match="share_prior needs learned shares"):
        get_config("hybrid-han-matd3", share_prior=1.0)
    assert get_config("hybrid-han-matd3", preset="uavopt-v4").priors.share_prior == 0.0
    assert get_config("han-matd3", preset="uavopt-v4").priors.share_prior == 1.0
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
            learner.update(random_batch(c, 32, step))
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


def test_prior_altitude_sets_or_drops_the_priors_altitude_entry():
    """uavopt-v6 pulls the horizontal offset only: moving the altitude entry leaves its
    prior loss unchanged, while v5's pull to z_min (-1) grows with it."""
    from rl.nets import flight_prior_loss

    v5 = get_config("han-matd3", "uavopt-v5")
    v6 = get_config("han-matd3", "uavopt-v6")
    assert v5.priors.prior_altitude == -1.0 and v6.priors.prior_altitude is None
    back = dataclasses.replace(v6, prior_altitude=-1.0, demo_altitude=-1.0, preset="uavopt-v5")
    assert back == v5
    pre = torch.randn(4, SC.n_uav, 3)
    up = pre.clone()
    up[..., 2] += 1.0
    torch.testing.assert_close(flight_prior_loss(v6, up), flight_prior_loss(v6, pre))
    assert (flight_prior_loss(v5, up) != flight_prior_loss(v5, pre)).all()
    expect = torch.tanh(pre[..., :2]).pow(2).sum(-1).mean(-1)
    torch.testing.assert_close(flight_prior_loss(v6, pre), expect)
    mid = get_config("han-matd3", "uavopt-v5", prior_altitude=0.0)
    expect = (torch.tanh(pre).pow(2)).sum(-1).mean(-1)
    torch.testing.assert_close(flight_prior_loss(mid, pre), expect)
    with pytest.raises(ConfigError, match="prior_altitude must lie in"):
        get_config("han-matd3", "uavopt-v5", prior_altitude=1.5)


def test_the_taught_slot_hybrid_runs_under_the_prior_presets_where_the_taught_one_cannot():
    with pytest.raises(ConfigError, match="flight_prior"):
        get_config("taught-han-matd3", "uavopt-v5")
    cfg = get_config("taught-slot-han-matd3", "uavopt-v5")
    enc = cfg.encoding
    assert (enc.allocation, enc.flight, cfg.demos.demo, cfg.preset) == (
        "slot", "kmeans", "kmeans", "uavopt-v5"
    )  # fmt: skip
    assert cfg.demos.bc_weight > 0 and cfg.priors.share_prior == 0.0


def test_every_config_field_is_in_exactly_one_part():
    from rl.config import CONFIG_PARTS, AlgoConfig

    listed = [k for keys in CONFIG_PARTS.values() for k in keys]
    assert len(listed) == len(set(listed))  # no field in two parts
    assert set(listed) == set(AlgoConfig("x").to_dict())
    cfg = get_config("matd3", "scratch-v1")
    flat = {k: v for part in cfg.parts().values() for k, v in part.items()}
    assert flat == cfg.to_dict()


def test_a_config_is_its_parts_built_and_replaced_by_flat_names():
    from rl.config import CONFIG_PARTS, FLAT_FIELDS, PART_OF, PART_TYPES, AlgoConfig, NetworkConfig

    cfg = get_config("matd3", "scratch-v1", actor_lr=1e-3, hidden=64)
    assert isinstance(cfg.networks, NetworkConfig)
    assert (cfg.learning.actor_lr, cfg.networks.hidden, cfg.get("hidden")) == (1e-3, 64, 64)
    wide = dataclasses.replace(cfg, hidden=256, gamma=0.9)
    assert (wide.networks.hidden, wide.learning.gamma, wide.learning.actor_lr) == (256, 0.9, 1e-3)
    assert wide.encoding == cfg.encoding and cfg.networks.hidden == 64  # frozen parts
    # the flat record: every field once, in FLAT_FIELDS' order, and back
    assert list(cfg.to_dict()) == list(FLAT_FIELDS)
    assert AlgoConfig.from_dict(cfg.to_dict()) == cfg
    assert set(PART_OF) | {"name", "update", "preset"} == set(FLAT_FIELDS)
    assert set(PART_TYPES) == set(CONFIG_PARTS) - {"algorithm"}
    # parts given whole, then flat names on top of them
    built = AlgoConfig("matd3", networks=NetworkConfig(encoder="mlp", hidden=32), layers=3)
    assert (built.networks.encoder, built.networks.hidden, built.networks.layers) == (
        "mlp",
        32,
        3,
    )


def test_each_part_checks_its_own_fields_and_the_config_those_across_parts():
    from rl.config import AlgoConfig, LearningConfig

    with pytest.raises(ConfigError, match="gamma must lie in"):
        LearningConfig(gamma=0.0)
    with pytest.raises(ConfigError, match="unknown config keys \\['widht'\\]"):
        AlgoConfig("x", widht=3)
    with pytest.raises(ConfigError, match="learning must be a LearningConfig"):
        AlgoConfig("x", learning={"gamma": 0.9})
    with pytest.raises(ConfigError, match="afterstate needs flight"):  # networks x encoding
        AlgoConfig("x", afterstate=True, encoder="mlp")
    with pytest.raises(ConfigError, match="update must be one of"):
        AlgoConfig("x", update="ppo")
    with pytest.raises(ConfigError, match="unknown config key 'widht'"):
        AlgoConfig("x").get("widht")
