"""The scale recipe (rl/scale.py, rl/buffer.py's StepBuffer, uavopt train-scale): a
tiny run end to end, seeding, resumption, what the buffer holds, the zero-output
spread, the TD3 update against a plain implementation, the other rules, the
curriculum, bad input, Ctrl-C and the throughput benchmark. Everything is tiny."""

import copy
import csv
import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import uavopt
from rl.buffer import StepBuffer
from rl.config import ConfigError, get_config
from rl.learner import Learner
from rl.nets import GRAPH_FIELDS, squash
from rl.policy import LearnedPolicy, load_policy
from rl.scale import (
    ScaleConfig,
    ScaleLearner,
    ScaleTrainer,
    actor_forward,
    critic_embed,
    heuristic_prior,
    train_scale,
)
from rl.train import dims_of
from tests.rl_common import TINY, rows, weights
from uavopt.rollout import run_episode

ROOT = Path(__file__).resolve().parents[1]
SC = uavopt.load_scenario("calibrated-v1")
#: a tiny scale run: 12 iterations of 8 scenarios, 6-slot episodes, two 3-slot
#: evaluations on 2 seeds
SMALL = ScaleConfig(
    steps=96,
    num_envs=8,
    updates_per_iter=2,
    warmup=16,
    eval_every=48,
    eval_seeds=(1000, 1001),
    eval_horizon=3,
    horizon=6,
    checkpoint_every=48,
)


def tiny(name: str = "han-matd3", **kw) -> object:
    return get_config(name, "scratch-v1", **{**TINY, **kw})


# -- a run end to end, seeding, resumption ------------------------------------------


def test_a_tiny_run_writes_a_policy_that_evaluate_loads(tmp_path, capsys):
    res = train_scale(tiny(), SC, 0, SMALL, tmp_path / "run", progress=False)
    assert (res.env_steps, res.updates) == (96, 2 * (12 - 2))  # from the warm-up's end
    assert res.samples == res.updates * 16
    for name in (
        "policy.pt",
        "best.pt",
        "checkpoint.pt",
        "train.csv",
        "eval.csv",
        "reference.csv",
        "curve.png",
        "record.json",
    ):
        assert (tmp_path / "run" / name).is_file(), name
    record = json.loads((tmp_path / "run" / "record.json").read_text())
    assert record["heuristic_prior"] is False and record["recipe"] == "scale"
    assert (
        record["last"]["env_steps"] == 96 and record["best"]["return"] >= record["last"]["return"]
    )
    assert record["reference"] == "kmeans-high" and record["eval_seeds"] == [1000, 1001]
    for f in ("policy.pt", "best.pt"):
        pol = load_policy(tmp_path / "run" / f)
        assert pol.meta["heuristic_prior"] is False
    best = load_policy(tmp_path / "run" / "best.pt").meta["selected"]
    assert best["reference"] == "kmeans-high" and {"d_return", "wins", "p_sign"} <= set(best)
    ev = list(csv.DictReader(open(tmp_path / "run" / "eval.csv")))
    assert [int(r["env_steps"]) for r in ev] == [48, 96]
    # paired against the reference on the same seeds: the difference is the policy's
    # mean less the reference's
    for r in ev:
        assert float(r["d_return"]) == pytest.approx(float(r["return"]) - float(r["ref_return"]))
    # the last evaluation is the policy's own episodes, as uavopt evaluate scores them
    from uavopt.cli import main

    main(
        [
            "evaluate",
            "--policy",
            str(tmp_path / "run"),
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
    mean = np.mean([float(r["return"]) for r in out])
    assert mean == pytest.approx(float(ev[-1]["return"]), rel=1e-9)


def test_the_same_seed_gives_the_same_numbers(tmp_path):
    a = train_scale(tiny(), SC, 3, SMALL, tmp_path / "a", progress=False)
    b = train_scale(tiny(), SC, 3, SMALL, tmp_path / "b", progress=False)
    c = train_scale(tiny(), SC, 4, SMALL, tmp_path / "c", progress=False)
    assert rows(a.out / "eval.csv") == rows(b.out / "eval.csv")
    assert rows(a.out / "train.csv") == rows(b.out / "train.csv")
    for k, v in weights(a.policy).items():
        assert torch.equal(v, weights(b.policy)[k])
    assert any(not torch.equal(v, weights(c.policy)[k]) for k, v in weights(a.policy).items())


@pytest.mark.parametrize("rho", [0.0, 0.8])
def test_a_resumed_run_equals_an_uninterrupted_one_with_the_ring_wrapping(rho, tmp_path):
    # 5 rows of 8 transitions for 12 iterations: the ring wraps and the log replays
    # (with correlated noise, whose state the checkpoint holds: stopped mid-episode)
    cfg = tiny(buffer_size=40)
    s = dataclasses.replace(SMALL, checkpoint_every=16, noise_correlation=rho)
    full = train_scale(cfg, SC, 1, s, tmp_path / "full", progress=False)
    part = ScaleTrainer(cfg, SC, 1, s, tmp_path / "cut")
    part.start(resume=True)
    part.run(progress=False, stop_after=56)  # stopped (after a checkpoint) at 56
    assert part.it == 7 and part.buffer.added == 7
    res = train_scale(cfg, SC, 1, s, tmp_path / "cut", progress=False)  # the same command
    assert (res.env_steps, res.updates) == (full.env_steps, full.updates)
    assert rows(res.out / "eval.csv") == rows(full.out / "eval.csv")
    assert rows(res.out / "train.csv") == rows(full.out / "train.csv")
    for k, v in weights(full.policy).items():
        assert torch.equal(v, weights(res.policy)[k])
    # another run's settings are refused, by name of what differs
    with pytest.raises(ValueError, match="belongs to another run"):
        train_scale(cfg, SC, 2, s, tmp_path / "cut", progress=False)


# -- the buffer holds what the critic reads; nothing is recomputed -------------------


def test_the_buffer_keeps_each_slot_once_and_serves_the_next_fields(tmp_path):
    cfg = tiny()
    tr = ScaleTrainer(cfg, SC, 0, SMALL, tmp_path)
    tr.start(resume=False)
    assert set(tr.fields) == {"obs", *GRAPH_FIELDS, "state"}
    assert set(tr.learner.critic_fields) | {"obs"} == set(tr.fields)
    outs = [dict(tr.cur)]
    for _ in range(7):  # over the episode's end (6 slots)
        tr.collect()
        outs.append(dict(tr.cur))
    buf = tr.buffer
    assert buf.final_num[:7].tolist() == [-1, -1, -1, -1, -1, 0, -1]
    gen = torch.Generator().manual_seed(0)
    batch = buf.sample(500, gen)
    assert set(batch) == {
        *tr.fields,
        *(f"next_{k}" for k in tr.fields),
        "action",
        "reward",
        "terminated",
    }
    # every sampled transition's fields are one row's output, its next fields the
    # next row's, except at the episode's end (row 5), where they are the final
    # output (not the next episode's first)
    obs = torch.stack([o["obs"] for o in outs])  # (rows + 1, B, N, obs_dim)
    flat = obs.flatten(0, 1)
    hits = (batch["obs"].flatten(1)[:, None, :] == flat.flatten(1)[None]).all(-1)
    assert (hits.sum(1) >= 1).all()
    idx = hits.float().argmax(1)
    row = idx // tr.b
    assert row.max() <= 5  # the newest row (6) waits for its next fields
    later = row != 5
    nxt = flat[(idx + tr.b)[later]]
    assert torch.equal(batch["next_obs"][later], nxt)
    end = ~later
    assert end.any()
    assert not torch.equal(batch["next_obs"][end], flat[(idx + tr.b)[end]])
    f = buf.final["obs"][0]  # the episode's final output
    assert torch.equal(batch["next_obs"][end], f[(idx % tr.b)[end]])


def test_an_update_recomputes_no_observation_graph_channel_or_clustering(tmp_path):
    import importlib

    channel = importlib.import_module("uavopt.channel")
    observe = importlib.import_module("uavopt.env.observe")
    policies = importlib.import_module("uavopt.policies")

    tr = ScaleTrainer(tiny(), SC, 0, SMALL, tmp_path)
    tr.start(resume=False)
    for _ in range(4):
        tr.collect()
    watched = {
        f.__code__
        for f in (
            channel.channel_state,
            observe.observe,
            observe.build_graph,
            observe.global_state,
            policies.kmeans_centroids,
            policies.kmeans_target,
        )
    }
    called = []

    def prof(frame, event, arg):
        if event == "call" and frame.f_code in watched:
            called.append(frame.f_code.co_name)

    batch = tr.buffer.sample(16, tr.learner.gen)
    sys.setprofile(prof)
    try:
        for _ in range(2):  # a critic update and an actor update
            tr.learner.update(batch)
    finally:
        sys.setprofile(None)
    assert called == []
    assert tr.learner.updates == 2


# -- from scratch: the zero output spreads the UAVs ----------------------------------


def test_the_zero_output_spreads_the_uavs_by_identity_and_is_not_kmeans():
    cfg = get_config("han-matd3", "scratch-v1")
    assert heuristic_prior(cfg) is False
    assert heuristic_prior(get_config("han-matd3", "uavopt-v6")) is True
    assert heuristic_prior(get_config("taught-slot-han-matd3", "uavopt-v6")) is True
    dims = dims_of(SC, cfg)
    lr = Learner(cfg, dims, "cpu", 0)
    with torch.no_grad():  # the head's output 0: the actor's "zero action"
        lr.actor.head.weights[-1].zero_()
        lr.actor.head.biases[-1].zero_()
    pol = LearnedPolicy(lr.actor, cfg, dims)
    ep = run_episode(SC, pol, 7, horizon=40, record=True)
    q = ep.uav_path[-1]
    angle = 2 * np.pi * np.arange(SC.n_uav) / SC.n_uav
    want = (0.5 * np.stack([np.cos(angle), np.sin(angle)], -1) + 1) / 2 * SC.area_side
    np.testing.assert_allclose(q[:, :2], want, atol=1e-6)  # reached and held
    np.testing.assert_allclose(q[:, 2], (SC.z_min + SC.z_max) / 2, atol=1e-6)
    gaps = [np.linalg.norm(q[i] - q[j]) for i in range(3) for j in range(i)]
    assert min(gaps) > 40 * SC.d_min  # far from colliding (433 m apart)
    # not k-means: the heuristic's hover points are elsewhere
    state = uavopt.reset(SC, np.random.default_rng(7))
    target = uavopt.policies.kmeans_target(SC, state, SC.z_max)
    assert np.abs(np.sort(target[:, 0]) - np.sort(want[:, 0])).max() > 1.0
    # the offset is no weight: policies without it load as before, and it is rebuilt
    assert "spread" not in lr.actor.state_dict()


# -- the TD3 update against a plain implementation ------------------------------------


def _plain_td3(ref: Learner, b: dict, update: int) -> None:
    """TD3 written out with the networks' own forward passes (Critic.forward,
    Actor.forward) and the same noise draws in the same order."""
    cfg, dims, gen = ref.cfg, ref.dims, ref.gen
    cin = {k: b[k] for k in ref.critic_fields}
    nin = {k: b[f"next_{k}"] for k in ref.critic_fields}
    with torch.no_grad():
        a2, _ = squash(cfg, dims, ref.actor_t(b["next_obs"]), "target", gen)
        q2 = ref.critic_t(nin, a2).min(-1).values
        y = b["reward"] + cfg.learning.gamma * (1 - b["terminated"]) * q2
    q = ref.critic(cin, b["action"])
    critic_loss = ((q - y[:, None]) ** 2).mean(0).sum()
    actor_grads = None
    if update % cfg.learning.policy_delay == 0:
        a, _ = squash(cfg, dims, ref.actor(b["obs"]), "train", gen)
        actor_loss = -ref.critic(cin, a)[:, 0].mean()  # the critic before its step
        actor_grads = torch.autograd.grad(actor_loss, list(ref.actor.parameters()))
    grads = torch.autograd.grad(critic_loss, list(ref.critic.parameters()))
    for p, g in zip(ref.critic.parameters(), grads, strict=True):
        p.grad = g
    ref.critic_opt.step()
    if actor_grads is not None:
        for p, g in zip(ref.actor.parameters(), actor_grads, strict=True):
            p.grad = g
        ref.actor_opt.step()
        with torch.no_grad():
            for net, tgt in ((ref.critic, ref.critic_t), (ref.actor, ref.actor_t)):
                for p, t in zip(net.parameters(), tgt.parameters(), strict=True):
                    t.mul_(1 - cfg.learning.tau).add_(cfg.learning.tau * p)


@pytest.mark.parametrize("name", ["han-matd3", "matd3"])
def test_the_td3_update_equals_a_plain_td3_and_delays_actor_and_targets(name, tmp_path):
    cfg = tiny(name, batch_size=32)
    tr = ScaleTrainer(cfg, SC, 0, SMALL, tmp_path)
    tr.start(resume=False)
    for _ in range(4):
        tr.collect()
    batch = tr.buffer.sample(32, torch.Generator().manual_seed(1))
    new = ScaleLearner(cfg, tr.dims, "cpu", 5)
    ref = Learner(cfg, tr.dims, "cpu", 5)
    # plain SGD in both: Adam's first steps turn round-off in a near-zero gradient
    # into a whole step of either sign
    for lr in (new, ref):
        lr.actor_opt = torch.optim.SGD(lr.actor.parameters(), lr=cfg.learning.actor_lr)
        lr.critic_opt = torch.optim.SGD(lr.critic.parameters(), lr=cfg.learning.critic_lr)
    actor0 = copy.deepcopy(new.actor.state_dict())
    targets0 = copy.deepcopy(new.critic_t.state_dict())
    for update in (1, 2, 3, 4):
        new.update(batch)
        _plain_td3(ref, batch, update)
        if update == 1:  # a critic step alone: actor and targets unchanged
            for k, v in new.actor.state_dict().items():
                assert torch.equal(v, actor0[k])
            for k, v in new.critic_t.state_dict().items():
                assert torch.equal(v, targets0[k])
        if update == 2:  # the delayed actor step and the targets' Polyak move
            assert any(not torch.equal(v, actor0[k]) for k, v in new.actor.state_dict().items())
            for k, v in new.critic_t.state_dict().items():
                want = (1 - cfg.learning.tau) * targets0[
                    k
                ] + cfg.learning.tau * new.critic.state_dict()[k]
                torch.testing.assert_close(v, want, rtol=1e-5, atol=1e-6)
        for net in ("actor", "critic", "actor_t", "critic_t"):
            for (k, v), w in zip(
                getattr(new, net).state_dict().items(),
                getattr(ref, net).state_dict().values(),
                strict=True,
            ):
                torch.testing.assert_close(v, w, rtol=2e-4, atol=2e-6, msg=f"{net}.{k}")
    assert new.updates == 4


def test_the_fast_forwards_equal_the_networks_own(tmp_path):
    cases = (("full", 0, "all"), ("no-het", 0, "all"), ("no-fusion", 0, "all"),
             ("full", 8, "all"), ("full", 8, "positions"))  # fmt: skip
    for variant, mt_head, flight_inputs in cases:
        cfg = tiny(han_variant=variant, mt_head=mt_head, flight_inputs=flight_inputs)
        tr = ScaleTrainer(cfg, SC, 0, SMALL, tmp_path / f"{variant}{mt_head}{flight_inputs}")
        tr.start(resume=False)
        tr.collect()
        lr, b = tr.learner, tr.buffer.data
        obs = b["obs"][0]
        torch.testing.assert_close(
            actor_forward(lr.actor, obs), lr.actor(obs), rtol=1e-5, atol=1e-6
        )
        inputs = {k: b[k][0] for k in lr.critic_fields}
        want = lr.critic.embed(lr.critic.prepare(inputs))
        got = critic_embed(lr.critic, lr.critic.prepare(inputs))
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
        g1 = torch.autograd.grad(lr.actor(obs).square().sum(), list(lr.actor.parameters()))
        g2 = torch.autograd.grad(
            actor_forward(lr.actor, obs).square().sum(), list(lr.actor.parameters())
        )
        for x, y in zip(g1, g2, strict=True):
            torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["maddpg", "masac", "han-matd3"])
def test_every_rule_fits_a_fixed_batch(name, tmp_path):
    cfg = tiny(name, batch_size=64, policy_delay=1 if name != "han-matd3" else 2)
    tr = ScaleTrainer(cfg, SC, 0, SMALL, tmp_path)
    tr.start(resume=False)
    for _ in range(6):
        tr.collect()
    batch = tr.buffer.sample(64, torch.Generator().manual_seed(2))
    losses = [float(tr.learner.update(batch)["critic_loss"]) for _ in range(40)]
    assert np.isfinite(losses).all()
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])


# -- the levers and the settings ----------------------------------------------------


def test_the_curricula_charge_the_learners_penalty_and_reach_the_scenarios(tmp_path):
    from types import SimpleNamespace

    sim = torch.tensor([0.5, 0.7, 0.85], dtype=torch.float64)
    miss = (sim < SC.delta_th).long()
    m = SimpleNamespace(
        cost=torch.full((3,), -0.2, dtype=torch.float64),
        penalty=SC.pen_semantic * miss.double(),
        similarity=sim,
        violations={"semantic": miss},
    )

    def reward(**kw):
        s = dataclasses.replace(SMALL, curriculum_steps=80, **kw)
        tr = ScaleTrainer(tiny(), SC, 0, s, tmp_path / str(sorted(kw.items())))
        out = []
        for it in (0, 5, 10, 20):  # transitions 0, 40, 80, 160
            tr.it = it
            out.append(tr.learn_reward(m).tolist())
        return np.array(out)

    own = (0.2 - SC.pen_semantic * miss.double()).tolist()
    np.testing.assert_allclose(reward(), [own] * 4, rtol=1e-6)
    th = reward(curriculum="delta_th", curriculum_start=0.6)  # δ_th 0.6, 0.7, 0.8, 0.8
    np.testing.assert_allclose(th[:, 0], [0.2 - 2, 0.2 - 2, 0.2 - 2, 0.2 - 2], rtol=1e-6)
    np.testing.assert_allclose(th[:, 1], [0.2, 0.2, 0.2 - 2, 0.2 - 2], rtol=1e-6)
    np.testing.assert_allclose(th[:, 2], [0.2] * 4, rtol=1e-6)
    w = reward(curriculum="penalty", curriculum_start=0.0)  # weight 0, 0.5, 1, 1
    np.testing.assert_allclose(w[:, 0], [0.2, 0.2 - 1, 0.2 - 2, 0.2 - 2], rtol=1e-6)
    np.testing.assert_allclose(reward(reward_scale=0.5), 0.5 * np.array([own] * 4), rtol=1e-6)


@pytest.mark.parametrize(
    "kw, fragment",
    [
        ({"num_envs": 0}, "num_envs"),
        ({"noise_min": 0.5, "noise_max": 0.1}, "noise_max must be >= noise_min"),
        ({"warmup": -1}, "warmup must be >= 0"),
        ({"curriculum": "alpha"}, "curriculum must be one of"),
        ({"curriculum": "penalty", "curriculum_start": 2.0}, "curriculum_start"),
        ({"reference": "mpc"}, "reference must be a heuristic"),
        ({"reward_scale": 0.0}, "reward_scale"),
        ({"noise_correlation": 1.0}, "noise_correlation must lie in"),
        ({"noise_correlation": -0.1}, "noise_correlation must lie in"),
    ],
)
def test_bad_settings_name_their_field(kw, fragment):
    with pytest.raises(ConfigError, match=fragment):
        ScaleConfig(**kw)


def test_the_trainer_refuses_what_it_does_not_run(tmp_path):
    with pytest.raises(ConfigError, match="known_cost with allocation"):
        cfg = get_config("hybrid-han-matd3", **{**TINY, "known_cost": True})
        ScaleTrainer(cfg, SC, 0, SMALL, tmp_path)
    with pytest.raises(ConfigError, match="flight_spread needs flight='waypoint'"):
        get_config("han-matd3", "uavopt-v6", flight_spread=0.5)


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rl", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        **kw,
    )


def test_bad_flags_are_one_line_and_exit_2(tmp_path):
    for args, fragment in [
        (["--num-envs", "0"], "--num-envs must be >= 1"),
        (["--curriculum-start", "3", "--curriculum", "penalty"], "--curriculum-start"),
        (["--algo-set", "flight=kmeans", "--algo-set", "flight_spread=0.5"], "flight_spread"),
    ]:
        r = _cli("train-scale", "--out", str(tmp_path), "--quiet", *args)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], r.stderr


def test_ctrl_c_checkpoints_exits_130_and_the_same_command_resumes(tmp_path):
    args = [
        "train-scale",
        "--algo",
        "matd3",
        "--num-envs",
        "8",
        "--steps",
        "100000",
        "--warmup",
        "16",
        "--batch-size",
        "16",
        "--algo-set",
        "hidden=16",
        "--updates-per-iter",
        "1",
        "--horizon",
        "6",
        "--eval-every",
        "16",
        "--eval-seeds",
        "1000",
        "--eval-horizon",
        "2",
        "--out",
        str(tmp_path),
        "--quiet",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "rl", *args],
        cwd=ROOT,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    run = None
    deadline = time.time() + 90
    while time.time() < deadline:
        found = list(tmp_path.glob("*/eval.csv"))
        if found:
            run = found[0].parent
            break
        time.sleep(0.2)
    assert run is not None, "no evaluation written"
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "checkpoint" in err
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    done = ckpt["iteration"] * 8
    assert done >= 16
    # the same command (a shorter --steps: a free setting) continues from there
    args[args.index("--steps") + 1] = str(done + 16)
    r = _cli(*args)
    assert r.returncode == 0, r.stderr
    assert torch.load(run / "checkpoint.pt", weights_only=False)["iteration"] * 8 == done + 16


def test_the_throughput_benchmark_runs_in_a_tiny_budget():
    r = subprocess.run(
        [
            sys.executable,
            "benchmarks/rl_throughput.py",
            "--seconds",
            "0.3",
            "--batches",
            "32",
            "--num-envs",
            "16",
            "--no-own-batch",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "uavopt-v6" in out and "scale" in out and "ratio new/old" in out
    assert "training loop (512 envs)" not in out and "training loop (16 envs)" in out


def test_a_step_buffer_refuses_rows_of_other_fields():
    buf = StepBuffer(32, 4, {"obs": ((2,), torch.float32)}, {"reward": ((), torch.float32)}, 6)
    with pytest.raises(KeyError, match="row fields"):
        buf.add({"obs": torch.zeros(4, 2)}, {})
    with pytest.raises(RuntimeError, match="complete transition"):
        buf.sample(2, torch.Generator())


def test_the_help_of_train_scale_loads_no_torch():
    probe = (
        "import sys, runpy\n"
        "sys.argv = ['uavopt', 'train-scale', '--help']\n"
        "try:\n    runpy.run_module('uavopt.cli', run_name='__main__')\n"
        "except SystemExit:\n    pass\n"
        "print('HEAVY', 'torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert "--updates-per-iter" in out.stdout and out.stdout.rstrip().endswith("HEAVY False")


def test_a_checkpoint_written_before_a_new_config_field_still_resumes(tmp_path):
    """A field added later at a default that keeps the old behaviour (here
    ``discrete_noise``) leaves an older run's checkpoint resumable; set away from its
    default, the run is another one."""
    cfg = tiny()
    s = dataclasses.replace(SMALL, checkpoint_every=16)
    part = ScaleTrainer(cfg, SC, 1, s, tmp_path / "cut")
    part.start(resume=True)
    part.run(progress=False, stop_after=56)
    ckpt = torch.load(part.ckpt, weights_only=False)
    del ckpt["identity"]["algo"]["discrete_noise"]  # as written before the field existed
    torch.save(ckpt, part.ckpt)
    res = train_scale(cfg, SC, 1, s, tmp_path / "cut", progress=False)
    assert res.env_steps == s.steps
    with pytest.raises(ValueError, match="belongs to another run"):
        train_scale(tiny(discrete_noise=0.5), SC, 1, s, tmp_path / "cut", progress=False)


def test_discrete_noise_scales_only_the_behaviour_policys_discrete_draws():
    """``discrete_noise = 0``: the explored offloading and migration are the executed
    ones (only the continuous entries get noise); 1 draws them; the relaxed training
    path is the same whatever the scale."""
    cfg0, cfg1 = tiny(discrete_noise=0.0), tiny()
    dims = dims_of(SC, cfg1)
    n, m = dims.n_uav, dims.n_mt
    pre = torch.randn(64, n, dims.act_dim, generator=torch.Generator().manual_seed(0))
    disc = slice(3, 3 + m + m * n)

    def act(cfg, mode):
        return squash(cfg, dims, pre.clone(), mode, torch.Generator().manual_seed(1))[0]

    exe = act(cfg1, "exec")
    assert torch.equal(torch.sign(act(cfg0, "explore")[..., disc]), torch.sign(exe[..., disc]))
    assert not torch.equal(torch.sign(act(cfg1, "explore")[..., disc]), torch.sign(exe[..., disc]))
    assert torch.equal(act(cfg0, "train"), act(cfg1, "train"))


def _fixed_batch_updates(tmp_path, name: str, field: str, weights, measure) -> dict:
    """For each weight of ``field``: a tiny trainer's 30 updates on one fixed batch
    (the first trainer's, after 6 slots); ``measure(trainer, batch)`` after over
    before, and whether the last update logged ``field``'s term."""
    batch, out = None, {}
    for w in weights:
        cfg = tiny(name, batch_size=64, policy_delay=1, **{field: w})
        tr = ScaleTrainer(cfg, SC, 0, SMALL, tmp_path / str(w))
        tr.start(resume=False)
        if batch is None:
            for _ in range(6):
                tr.collect()
            batch = tr.buffer.sample(64, torch.Generator().manual_seed(2))
        before = measure(tr, batch)
        outs = [tr.learner.update(batch) for _ in range(30)]
        out[w] = (measure(tr, batch) / before, outs[-1])
    return out


def _preact_size(tr: ScaleTrainer, batch: dict) -> float:
    with torch.no_grad():
        return float(actor_forward(tr.learner.actor, batch["obs"]).pow(2).sum())


@pytest.mark.parametrize("name", ["han-matd3", "maddpg"])
def test_the_preactivation_penalty_pulls_the_actor_out_of_saturation(name, tmp_path):
    """``preact_penalty`` adds its term to the TD3/DDPG actor loss (logged as
    ``preact``): with a large weight the actor's Σ pre² falls on a fixed batch; at
    0 nothing is added and nothing logged."""
    got = _fixed_batch_updates(tmp_path, name, "preact_penalty", (0.0, 1.0), _preact_size)
    assert "preact" not in got[0.0][1] and "preact" in got[1.0][1]
    assert got[1.0][0] < 0.8 * min(1.0, got[0.0][0]), got


# -- known_cost: the critic learns Q - r, the actor gets the model's slot gradient ----


def _known_batch(tmp_path, slots: int, size: int, seed: int, name="han-matd3", **kw):
    """A known_cost trainer (config ``tiny(name, known_cost=True, **kw)``) after
    ``slots`` collected slots, and a batch of ``size`` sampled from its buffer."""
    cfg = tiny(name, known_cost=True, **kw)
    tr = ScaleTrainer(cfg, SC, 0, SMALL, tmp_path)
    tr.start(resume=False)
    for _ in range(slots):
        tr.collect()
    return tr, tr.buffer.sample(size, torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("name", ["han-matd3", "masac"])
def test_known_cost_charges_what_the_environment_charged(name, tmp_path):
    """The buffer keeps each slot's model state and its reward's cost part; the
    exact cost the critic's target reads reproduces what the environment charged
    for the executed action, the rest of the reward is the penalties (≤ 0), and
    the relaxed cost the actor ascends has a gradient on every agent."""
    tr, b = _known_batch(tmp_path, 8, 200, 0, name)  # over the episode's end (6 slots)
    assert {f"sim_{k}" for k in ("uav_pos", "mt_pos", "task_bits", "battery")} <= set(tr.fields)
    known = tr.learner.known
    got = known.reward(b, "", b["action"])
    np.testing.assert_allclose(got.numpy(), b["cost_reward"].numpy(), rtol=1e-4, atol=1e-5)
    assert (b["reward"] - b["cost_reward"] <= 1e-5).all()
    assert (b["reward"] - b["cost_reward"] < -1).any()  # some slots miss δ_th
    a = b["action"].clone().requires_grad_()
    r = known.relaxed_reward(b, a)
    assert r.shape == (200,) and torch.isfinite(r).all()
    r.sum().backward()
    assert (a.grad.abs().flatten(2).sum(-1) > 0).all()
    out = tr.learner.update(b)
    assert torch.isfinite(out["critic_loss"])


def test_known_cost_is_refused_by_the_on_policy_trainer(tmp_path):
    from rl.ppo import PPOConfig, PPOTrainer

    with pytest.raises(ConfigError, match="known_cost"):
        PPOTrainer(tiny("mappo", known_cost=True), SC, 0, SMALL, PPOConfig(), tmp_path / "b")


def test_the_lookahead_term_reaches_the_flight_and_needs_known_cost(tmp_path):
    """κ(s, a) (``lookahead_cost``) is the relaxed cost of the allocation at the
    positions the flight leads to: a flight whose target is the UAV's own position
    hovers, so κ is γ times the slot's own relaxed reward (both charge the hover's
    energy); its gradient reaches the flight entries; the update runs; without
    known_cost it is refused."""
    with pytest.raises(ConfigError, match="lookahead_cost needs known_cost"):
        tiny(lookahead_cost=True)
    tr, b = _known_batch(tmp_path, 4, 64, 1, lookahead_cost=True, gamma=0.9)
    cfg = tr.cfg
    known = tr.learner.known
    a = b["action"].clone()
    # waypoint flight whose target is the UAV itself: its position scaled into [-1, 1]
    pos = b["sim_uav_pos"].double()
    lo = torch.tensor([0.0, 0.0, SC.z_min], dtype=torch.float64)
    hi = torch.tensor([SC.area_side, SC.area_side, SC.z_max], dtype=torch.float64)
    a[..., :3] = ((pos - lo) / (hi - lo) * 2 - 1).float()
    kappa = known.lookahead(b, "", a, cfg.learning.gamma)
    own = known.relaxed_reward(b, a)  # -C̃ at the same positions
    np.testing.assert_allclose(
        kappa.numpy(), (cfg.learning.gamma * own).numpy(), rtol=1e-3, atol=1e-3
    )
    g = b["action"].clone().requires_grad_()
    known.lookahead(b, "", g, cfg.learning.gamma).sum().backward()
    assert g.grad[..., :3].abs().sum() > 0
    assert g.grad[..., 3:].abs().sum() == 0  # the allocation is held fixed
    assert torch.isfinite(tr.learner.update(b)["critic_loss"])


def test_the_smooth_penalty_joins_the_known_part(tmp_path):
    """With known_penalty_width the stored known part is the cost plus the smooth
    δ_th penalty of the executed decision, what the exact known part of the
    critic's target reproduces; without known_cost the field is refused."""
    with pytest.raises(ConfigError, match="known_penalty_width needs known_cost"):
        tiny(known_penalty_width=0.02)
    tr, b = _known_batch(tmp_path, 4, 100, 3, known_penalty_width=0.02)
    known = tr.learner.known
    got = known.reward(b, "", b["action"])
    np.testing.assert_allclose(got.numpy(), b["cost_reward"].numpy(), rtol=1e-4, atol=1e-4)
    assert (b["cost_reward"] < -1.0).any()  # slots near or below δ_th charge the smooth penalty
    a = b["action"].clone().requires_grad_()
    known.relaxed_reward(b, a).sum().backward()
    assert torch.isfinite(a.grad).all() and a.grad[..., 3 : 3 + SC.n_mt].abs().sum() > 0


def test_the_placement_term_is_the_models_potential_where_the_flight_leads(tmp_path):
    """With shaping and known_cost, F(s, a) is κ (γ δ̄ - δ̄) of rl.train.placement_potential
    (numpy) at the positions the executed flight reached in the environment (the
    next slot's UAV positions, the MTs where they were); the actor's part has a
    gradient in the flight's entries, upwards in altitude on most states (the
    channel of SPEC §3 gains with the elevation); without known_cost the scale
    trainer refuses it."""
    from rl.train import placement_potential
    from uavopt import State

    with pytest.raises(ConfigError, match="shaping without known_cost"):
        ScaleTrainer(tiny(shaping=1.0), SC, 0, SMALL, tmp_path / "x")
    tr, b = _known_batch(tmp_path, 5, 40, 4, shaping=2.0)  # inside the 6-slot episodes
    known = tr.learner.known
    got = known.shaping_term(b, "", b["action"]).double().numpy()

    def potential(prefix_uav: str) -> np.ndarray:
        z = np.zeros(b["sim_task_bits"].shape)
        st = State(uav_pos=b[prefix_uav].double().numpy(), mt_pos=b["sim_mt_pos"].double().numpy(),
                   mt_vel=z, mt_heading=z, mt_heading_mean=z, task_bits=z,
                   battery=b["sim_battery"].double().numpy(), t=0)  # fmt: skip
        return placement_potential(SC, st)

    want = 2.0 * (tr.cfg.learning.gamma * potential("next_sim_uav_pos") - potential("sim_uav_pos"))
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    a = torch.zeros_like(b["action"]).requires_grad_()
    known.shaping_term(b, "", a).sum().backward()
    assert a.grad[..., 3:].abs().sum() == 0 and a.grad[..., :3].abs().sum() > 0
    assert (a.grad[..., 2] > 0).float().mean() > 0.6


# -- levers on the flight: correlated exploration, a smoothness term ------------------


def test_correlated_noise_is_an_ar1_draw_redrawn_at_each_episode(tmp_path):
    """With ``noise_correlation`` ρ the behaviour noise of consecutive slots
    correlates at about ρ (unit variance), is independent across episodes, and the
    behaviour actions differ from ρ = 0's; ρ = 0 keeps no noise state."""
    s = dataclasses.replace(SMALL, noise_correlation=0.9, num_envs=64, warmup=0)
    tr = ScaleTrainer(tiny(), SC, 0, s, tmp_path / "a")
    tr.start(resume=False)
    draws = []
    for _ in range(5):  # a 6-slot episode
        tr.iterate()
        draws.append(tr.eps.clone())
    tr.iterate()  # its last slot: the noise state is dropped where it ends
    assert tr.eps is None
    tr.iterate()  # the next episode's first slot: a fresh draw
    x = torch.stack(draws)
    lag1 = float((x[1:] * x[:-1]).mean() / x.pow(2).mean())
    assert 0.8 < lag1 < 0.97, lag1
    assert 0.8 < float(x.pow(2).mean()) < 1.2
    fresh = float((tr.eps * draws[-1]).mean())
    assert abs(fresh) < 0.1, fresh
    plain = ScaleTrainer(
        tiny(), SC, 0, dataclasses.replace(s, noise_correlation=0.0), tmp_path / "b"
    )
    plain.start(resume=False)
    plain.collect()
    assert plain.eps is None


def _flight_change(tr: ScaleTrainer, batch: dict) -> float:
    """Σ ||f(o) - f(o')||² of the actor's flight over a batch."""
    with torch.no_grad():
        now = torch.tanh(actor_forward(tr.learner.actor, batch["obs"])[..., :3])
        nxt = torch.tanh(actor_forward(tr.learner.actor, batch["next_obs"])[..., :3])
    return float((now - nxt).pow(2).sum())


@pytest.mark.parametrize("name", ["han-matd3", "masac"])
def test_the_flight_smoothness_term_pulls_consecutive_flights_together(name, tmp_path):
    """``flight_smoothness`` adds ``λ Σ ||f(o) - f(o')||²`` of the actor's flight to
    its loss (logged as ``smooth``): with a large weight the flight's change from a
    slot to the next falls on a fixed batch; at 0 nothing is added and nothing logged."""
    got = _fixed_batch_updates(tmp_path, name, "flight_smoothness", (0.0, 10.0), _flight_change)
    assert "smooth" not in got[0.0][1] and "smooth" in got[10.0][1]
    assert got[10.0][0] < 0.5 * min(1.0, got[0.0][0]), got


def test_the_on_policy_trainer_refuses_the_actor_loss_terms(tmp_path):
    from rl.ppo import PPOConfig, PPOTrainer

    for field in ("flight_smoothness", "preact_penalty"):
        with pytest.raises(ConfigError, match=field):
            PPOTrainer(tiny("mappo", **{field: 0.1}), SC, 0, SMALL, PPOConfig(), tmp_path)


# -- mixed precision -----------------------------------------------------------------


@pytest.mark.parametrize("name", ["han-matd3", "matd3", "masac"])
def test_a_bfloat16_update_tracks_the_float32_one(name, tmp_path):
    from rl.nets import full_precision

    cfg = tiny(name, batch_size=32, known_cost=True, mt_head=8, policy_delay=1)
    tr = ScaleTrainer(cfg, SC, 0, SMALL, tmp_path)
    tr.start(resume=False)
    for _ in range(4):
        tr.collect()
    batch = tr.buffer.sample(32, torch.Generator().manual_seed(1))
    lrs = {p: ScaleLearner(cfg, tr.dims, "cpu", 5, precision=p) for p in ("float32", "bfloat16")}
    outs = {p: [lr.update(batch) for _ in range(3)] for p, lr in lrs.items()}
    for a, b in zip(outs["float32"], outs["bfloat16"], strict=True):
        for k in a:  # bfloat16 keeps 8 bits of mantissa: agreement to a few percent
            torch.testing.assert_close(b[k], a[k], rtol=0.05, atol=0.02)
    assert any(not torch.equal(outs["float32"][-1][k], v) for k, v in outs["bfloat16"][-1].items())
    # float32 weights and optimiser state, float32 outputs under autocast
    lr = lrs["bfloat16"]
    assert all(p.dtype == torch.float32 for p in lr.actor.parameters())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pre = actor_forward(lr.actor, batch["obs"])
        hidden = torch.addmm(torch.zeros(2), torch.ones(4, 3), torch.ones(3, 2))
        with full_precision(hidden):
            kept = torch.addmm(torch.zeros(2), torch.ones(4, 3), torch.ones(3, 2))
    assert pre.dtype == torch.float32 and kept.dtype == torch.float32
    assert hidden.dtype == torch.bfloat16  # (what autocast does to the hidden layers)


def test_bfloat16_is_refused_where_it_would_be_emulated_and_by_the_on_policy_trainer(
    tmp_path, monkeypatch
):
    from rl.ppo import PPOConfig, PPOTrainer
    from rl.scale import check_precision

    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    with pytest.raises(ConfigError, match="UAVOPT_NATIVE_KERNELS=1"):
        check_precision("bfloat16", torch.device("cpu"))
    check_precision("float32", torch.device("cpu"))  # float32: nothing to refuse
    check_precision("bfloat16", torch.device("cuda"))  # (a GPU runs it natively)
    with pytest.raises(ConfigError, match="UAVOPT_NATIVE_KERNELS"):
        ScaleTrainer(
            tiny("matd3"), SC, 0, dataclasses.replace(SMALL, precision="bfloat16"), tmp_path
        )
    with pytest.raises(ConfigError, match="precision must be one of"):
        dataclasses.replace(SMALL, precision="float16")
    with pytest.raises(ConfigError, match="on-policy update runs in float32"):
        PPOTrainer(
            tiny("mappo"),
            SC,
            0,
            dataclasses.replace(SMALL, precision="bfloat16"),
            PPOConfig(),
            tmp_path,
        )


def test_the_throughput_benchmark_times_bfloat16_where_the_cpu_runs_it(tmp_path):
    import os

    cmd = [sys.executable, "benchmarks/rl_throughput.py", "--seconds", "0.3", "--batches", "32"]
    cmd += ["--num-envs", "16", "--no-own-batch", "--no-ppo", "--bf16"]
    env = {k: v for k, v in os.environ.items() if k not in ("UAVOPT_NATIVE_KERNELS",)}
    env.pop("ONEDNN_MAX_CPU_ISA", None)
    pinned = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=120, env=env)
    assert pinned.returncode != 0 and "UAVOPT_NATIVE_KERNELS=1" in pinned.stderr
    native = {**env, "UAVOPT_NATIVE_KERNELS": "1"}
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=180, env=native)
    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    if "avx512_bf16" in flags or "amx_bf16" in flags:
        assert r.returncode == 0, r.stderr
        assert "scale bfloat16" in r.stdout
    else:  # a CPU without AVX512-BF16 or AMX: refused, by name
        assert r.returncode != 0 and "no native bfloat16" in r.stderr


@pytest.mark.parametrize("name", ["slot-han-matd3", "hybrid-han-matd3"])
def test_a_hybrid_steps_the_solvers_decision_at_the_actors_flight(name, tmp_path):
    """With ``allocation`` the scale trainer's environments execute what
    ``rl.policy.set_shares`` makes of the actor's decision (``"slot"``: the slot
    solver's offloading, migration and shares at the actor's flight; ``"kkt"``: the
    exact shares), on the torch device; the run ends with a policy that evaluates the
    same way and is recorded as leaning on a model (``heuristic_prior``)."""
    from rl.policy import set_shares
    from uavopt.env import BatchedEnv

    cfg = tiny(name, mt_head=0)
    tr = ScaleTrainer(cfg, SC, 0, SMALL, tmp_path / "run")
    tr.start(resume=False)
    a = (
        torch.rand(
            SMALL.num_envs, SC.n_uav, tr.dims.act_dim, generator=torch.Generator().manual_seed(1)
        )
        * 2
        - 1
    )
    raw = tr.dims.to_env(a)
    got = tr.env.decode(raw)
    plain = BatchedEnv.decode(tr.env, raw)  # the actor's own decision
    want = set_shares(cfg.encoding.allocation, SC, tr.env.env_state.sim.to(None), plain.to(None),
                      cfg.encoding.slot_completion)  # fmt: skip
    for f in ("offload", "migrate", "bw", "bw_mig", "cpu", "speed", "heading", "pitch"):
        np.testing.assert_allclose(np.asarray(getattr(got, f)), np.asarray(getattr(want, f)))
    np.testing.assert_allclose(np.asarray(got.speed), np.asarray(plain.speed))  # its flight
    if cfg.encoding.allocation == "slot":  # the solver's offloading, not the actor's
        assert not np.array_equal(np.asarray(got.offload), np.asarray(plain.offload))
    short = dataclasses.replace(SMALL, steps=48, eval_every=48)
    res = train_scale(cfg, SC, 0, short, tmp_path / "r", progress=False)
    rec = json.loads((res.out / "record.json").read_text())
    assert rec["heuristic_prior"] is True
    pol = load_policy(str(res.policy))
    assert pol.cfg.encoding.allocation == cfg.encoding.allocation


def test_print_run_names_the_folder_a_run_writes_and_trains_nothing(tmp_path):
    """``--print-run``: the run folder these flags name (the overrides sorted, the
    free fields such as ``--steps`` left out), nothing created; what
    ``benchmarks/scale_table.py`` locks by."""
    base = ["train-scale", "--out", str(tmp_path / "runs"), "--print-run", "--algo", "matd3"]
    one = _cli(*base, "--steps", "10", "--algo-set", "mt_head=8", "--algo-set", "shaping=1.0")
    two = _cli(*base, "--steps", "99", "--algo-set", "shaping=1.0", "--algo-set", "mt_head=8")
    assert one.returncode == 0 and two.returncode == 0, one.stderr + two.stderr
    assert one.stdout == two.stdout
    name = Path(one.stdout.strip()).name
    assert name == "matd3_scale-scratch-v1+mt_head=8+shaping=1.0_calibrated-v1_seed0"
    assert not (tmp_path / "runs").exists()
