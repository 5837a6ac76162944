"""The on-policy learner (rl/ppo.py, uavopt train-scale --algo mappo / ippo): a tiny
run end to end, seeding, resumption inside a rollout, GAE against its definition,
the squashed Gaussian's density, the clipped surrogate's gradient, the value
networks and bad flags. Everything is tiny."""

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import uavopt
from rl.config import ON_POLICY, ConfigError, get_config
from rl.nets import squash
from rl.policy import load_policy
from rl.ppo import (
    CentralValue,
    LocalValue,
    PPOConfig,
    PPOLearner,
    PPOTrainer,
    clipped_surrogate,
    gae,
    gaussian_log_prob,
    ppo_update,
    squashed_log_prob,
    train_ppo,
)
from rl.scale import ScaleConfig, heuristic_prior
from rl.train import dims_of
from tests.rl_common import TINY, inputs, rows, weights

ROOT = Path(__file__).resolve().parents[1]
SC = uavopt.load_scenario("calibrated-v1")
#: 12 iterations of 8 scenarios, 6-slot episodes, rollouts of 4 slots (an episode
#: ends inside the second rollout), two 3-slot evaluations on 2 seeds
SMALL = ScaleConfig(
    steps=96,
    num_envs=8,
    eval_every=48,
    eval_seeds=(1000, 1001),
    eval_horizon=3,
    horizon=6,
    checkpoint_every=48,
)
PPO = PPOConfig(rollout_len=4, epochs=2)


def tiny(name: str = "han-mappo", **kw) -> object:
    return get_config(name, "scratch-v1", **{**TINY, "batch_size": 12, **kw})


# -- a run end to end, seeding, resumption ------------------------------------------


def test_a_tiny_run_writes_a_policy_that_evaluate_scores(tmp_path):
    res = train_ppo(tiny(), SC, 0, SMALL, PPO, tmp_path / "run", progress=False)
    # 3 rollouts of 32 transitions, 2 epochs of minibatches of 12 (3 of them: 12, 12, 8)
    assert res.env_steps == 96 and res.updates == 3 * 2 * 3 and res.samples == 3 * 2 * 32
    run = tmp_path / "run"
    for name in ("policy.pt", "best.pt", "checkpoint.pt", "train.csv", "eval.csv", "record.json"):
        assert (run / name).is_file(), name
    assert not (run / "replay").exists()  # no replay buffer
    record = json.loads((run / "record.json").read_text())
    assert record["heuristic_prior"] is False and record["algo"] == "han-mappo"
    assert record["ppo"]["rollout_len"] == 4 and "warmup" not in record["scale"]
    assert record["reference"] == "kmeans-high" and record["last"]["env_steps"] == 96
    train = list(csv.DictReader(open(run / "train.csv")))
    assert len(train) == 2 and all(np.isfinite(float(r["v_loss"])) for r in train)
    pol = load_policy(run)
    assert pol.meta["heuristic_prior"] is False and pol.cfg.update == "mappo"
    from uavopt.cli import main

    main(
        [
            "evaluate",
            "--policy",
            str(run),
            "--seeds",
            "1000,1001",
            "--horizon",
            "3",
            "--out",
            str(tmp_path / "res"),
            "--quiet",
        ]
    )
    out = list(csv.DictReader(open(next((tmp_path / "res").glob("*.csv")))))
    ev = list(csv.DictReader(open(run / "eval.csv")))
    mean = np.mean([float(r["return"]) for r in out])
    assert mean == pytest.approx(float(ev[-1]["return"]), rel=1e-9)


def test_the_same_seed_gives_the_same_numbers(tmp_path):
    cfg = tiny("ippo")
    a = train_ppo(cfg, SC, 3, SMALL, PPO, tmp_path / "a", progress=False)
    b = train_ppo(cfg, SC, 3, SMALL, PPO, tmp_path / "b", progress=False)
    c = train_ppo(cfg, SC, 4, SMALL, PPO, tmp_path / "c", progress=False)
    assert rows(a.out / "eval.csv") == rows(b.out / "eval.csv")
    assert rows(a.out / "train.csv") == rows(b.out / "train.csv")
    for k, v in weights(a.policy).items():
        assert torch.equal(v, weights(b.policy)[k])
    assert any(not torch.equal(v, weights(c.policy)[k]) for k, v in weights(a.policy).items())


def test_a_run_resumed_inside_a_rollout_equals_an_uninterrupted_one(tmp_path):
    cfg = tiny("mappo")
    s = dataclasses.replace(SMALL, checkpoint_every=16)
    full = train_ppo(cfg, SC, 1, s, PPO, tmp_path / "full", progress=False)
    part = PPOTrainer(cfg, SC, 1, s, PPO, tmp_path / "cut")
    part.start(resume=True)
    part.run(progress=False, stop_after=48)  # 6 iterations: 2 slots into the 2nd rollout
    assert part.it == 6 and part.rollout.t == 2
    res = train_ppo(cfg, SC, 1, s, PPO, tmp_path / "cut", progress=False)  # the same command
    assert (res.env_steps, res.updates, res.samples) == (full.env_steps, full.updates, full.samples)
    assert rows(res.out / "eval.csv") == rows(full.out / "eval.csv")
    assert rows(res.out / "train.csv") == rows(full.out / "train.csv")
    for k, v in weights(full.policy).items():
        assert torch.equal(v, weights(res.policy)[k])
    # other PPO settings are another run
    with pytest.raises(ValueError, match="belongs to another run"):
        other = dataclasses.replace(PPO, epochs=3)
        train_ppo(cfg, SC, 1, s, other, tmp_path / "cut", progress=False)


# -- GAE, the density, the surrogate ---------------------------------------------------


def test_gae_equals_its_definition_with_truncation_inside_the_rollout():
    g = torch.Generator().manual_seed(0)
    t_len, b, k, gamma, lam = 7, 3, 2, 0.9, 0.8
    reward = torch.randn((t_len, b), generator=g)
    value = torch.randn((t_len, b, k), generator=g)
    next_value = torch.randn((t_len, b, k), generator=g)
    last = torch.randn((b, k), generator=g)
    done = torch.zeros(t_len, b)
    done[2] = 1.0  # a horizon: bootstrap from the final state's value, no carry
    done[4, 1] = 1.0
    terminated = torch.zeros(t_len, b)
    terminated[4, 1] = 1.0  # a terminal state: no bootstrap either
    adv, ret = gae(reward, value, next_value, done, terminated, last, gamma, lam)

    def v_next(t, i, j):
        if done[t, i]:
            return 0.0 if terminated[t, i] else float(next_value[t, i, j])
        return float(value[t + 1, i, j]) if t + 1 < t_len else float(last[i, j])

    for i in range(b):
        for j in range(k):
            for t in range(t_len):
                # A_t = Σ_l (γλ)^l δ_{t+l} up to and including the slot that ends it
                want, w = 0.0, 1.0
                for u in range(t, t_len):
                    delta = float(reward[u, i]) + gamma * v_next(u, i, j) - float(value[u, i, j])
                    want += w * delta
                    if done[u, i]:
                        break
                    w *= gamma * lam
                assert float(adv[t, i, j]) == pytest.approx(want, rel=1e-5, abs=1e-5)
    torch.testing.assert_close(ret, adv + value)
    # λ = 1 without episode ends: the discounted return to the bootstrap, less V
    zeros = torch.zeros(t_len, b)
    _adv1, ret1 = gae(reward, value, next_value, zeros, zeros, last, gamma, 1.0)
    mc = last.clone()
    for t in reversed(range(t_len)):
        mc = reward[t, :, None] + gamma * mc
        torch.testing.assert_close(ret1[t], mc, rtol=1e-5, atol=1e-5)


def test_the_squashed_log_prob_equals_a_tanh_transformed_normal():
    from torch.distributions import Normal, TransformedDistribution
    from torch.distributions.transforms import TanhTransform

    cfg = tiny("mappo")
    dims = dims_of(SC, cfg)
    g = torch.Generator().manual_seed(1)
    shape = (5, dims.n_uav, dims.act_dim)
    mean = torch.randn(shape, generator=g, dtype=torch.float64)
    log_std = 0.3 * torch.randn(shape[1:], generator=g, dtype=torch.float64)
    u = mean + log_std.exp() * torch.randn(shape, generator=g, dtype=torch.float64)
    got = squashed_log_prob(mean, log_std, u, dims)
    # the reference: tanh-transformed normals on flight and shares, normals elsewhere
    m = dims.n_mt
    sq = torch.zeros(dims.act_dim, dtype=torch.bool)
    sq[:3] = True
    sq[3 + m + m * dims.n_uav :] = True
    normal = Normal(mean, log_std.exp())
    tanh_d = TransformedDistribution(Normal(mean, log_std.exp()), [TanhTransform()])
    a = torch.tanh(u).clamp(-1 + 1e-15, 1 - 1e-15)
    want = torch.where(sq, tanh_d.log_prob(a), normal.log_prob(u)).sum(-1)
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(gaussian_log_prob(mean, log_std, u), normal.log_prob(u).sum(-1))
    # the Jacobian does not depend on the parameters: it cancels in the ratio
    mean2 = mean + 0.1
    r_sq = squashed_log_prob(mean2, log_std, u, dims) - got
    r_g = gaussian_log_prob(mean2, log_std, u) - gaussian_log_prob(mean, log_std, u)
    torch.testing.assert_close(r_sq, r_g)


def test_the_clipped_surrogate_has_no_gradient_where_the_clip_holds():
    clip = 0.2
    ratio = torch.tensor([0.5, 0.9, 1.1, 1.5, 0.5, 0.9, 1.1, 1.5], requires_grad=True)
    adv = torch.tensor([1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0])
    (grad,) = torch.autograd.grad(clipped_surrogate(ratio, adv, clip), ratio)
    # A > 0: the ratio is held above 1 + ε (no further increase pays); below 1 - ε
    # the unclipped term is the smaller objective and keeps its gradient. A < 0:
    # the reverse
    zero = torch.tensor([False, False, False, True, True, False, False, False])
    assert (grad[zero] == 0).all()
    n = len(ratio)
    torch.testing.assert_close(grad[~zero], -adv[~zero] / n)


def test_an_update_raises_the_density_of_actions_with_a_positive_advantage():
    cfg = tiny("ippo", batch_size=64)
    dims = dims_of(SC, cfg)
    lr = PPOLearner(cfg, PPO, dims, "cpu", 0)
    obs = inputs((64,), 3)["obs"]
    u, logp, _a, v = lr.act({"obs": obs})
    adv = torch.randn((64, dims.n_uav), generator=torch.Generator().manual_seed(2))
    batch = {"obs": obs, "u": u, "logp": logp, "value": v, "adv": adv, "ret": v + adv}
    ppo_update(lr, batch, dataclasses.replace(PPO, epochs=4, norm_adv=False))
    with torch.no_grad():
        from rl.scale import actor_forward

        new = gaussian_log_prob(actor_forward(lr.actor, obs), lr.log_std, u)
    change = new - logp
    assert float((change * adv).mean()) > 0  # the surrogate ascended
    assert lr.updates == 4 and lr.samples == 4 * 64


# -- the networks, the config, the flags ----------------------------------------------


def test_the_value_networks_read_what_their_algorithm_says():
    x = inputs((4,), 5)
    for name in ("han-mappo", "mappo", "han-ippo", "ippo"):
        cfg = tiny(name)
        dims = dims_of(SC, cfg)
        lr = PPOLearner(cfg, PPO, dims, "cpu", 0)
        assert isinstance(lr.value, CentralValue if "mappo" in name else LocalValue)
        v = lr.value_of(x)
        assert v.shape == (4, 1 if "mappo" in name else SC.n_uav)
        own = lr.value(x) if "mappo" in name else lr.value(x["obs"]).squeeze(-1)
        torch.testing.assert_close(v, own, rtol=1e-5, atol=1e-6)
        # the executed action is the actor's deterministic decoding of the sample, and
        # the untrained policy's mean is the zero action
        u, _lp, a, _v = lr.act(x)
        torch.testing.assert_close(a, squash(cfg, dims, u, "exec")[0])
        with torch.no_grad():
            mean = lr.actor(x["obs"]) - lr.actor.spread
        assert float(mean.abs().max()) < 0.05
    assert sorted(ON_POLICY) == ["han-ippo", "han-mappo", "ippo", "mappo"]
    assert heuristic_prior(get_config("han-mappo", "scratch-v1")) is False
    # a state value reads no action: the preset's afterstate is dropped, an explicit
    # one refused
    assert get_config("han-mappo", "scratch-v1").networks.afterstate is False
    with pytest.raises(ConfigError, match="afterstate"):
        PPOTrainer(tiny(afterstate=True), SC, 0, SMALL, PPO, "/nonexistent/never")
    # actor-loss pulls of the off-policy presets have no on-policy term: refused
    with pytest.raises(ConfigError, match="flight_prior"):
        PPOTrainer(get_config("han-mappo", "uavopt-v6", **TINY), SC, 0, SMALL, PPO, "/nonexistent")
    with pytest.raises(ConfigError, match="gae_lambda"):
        PPOConfig(gae_lambda=1.5)


def test_bad_flags_are_one_line_and_exit_2(tmp_path):
    for args, fragment in [
        (["--algo", "han-mappo", "--warmup", "10"], "--warmup does not apply to --algo han-mappo"),
        (["--algo", "matd3", "--epochs", "3"], "--epochs applies to --algo mappo"),
        (["--algo", "ippo", "--rollout-len", "0"], "--rollout-len must be >= 1"),
    ]:
        r = subprocess.run(
            [sys.executable, "-m", "rl", "train-scale", "--out", str(tmp_path), "--quiet", *args],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=120,
        )
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], r.stderr
