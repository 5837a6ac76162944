"""Training and using learners (rl/train.py, rl/policy.py, rl/cli.py): every
algorithm trains, resumption, seeding, the policy wrapper, the CLI, shipped
policies, afterstates, n-step targets, the reward head. Everything is tiny."""

import csv
import dataclasses

import numpy as np
import pytest
import torch

import uavopt
from rl.checkpoint import run_identity, with_added_fields
from rl.config import (
    AlgoConfig,
    ConfigError,
    get_config,
)
from rl.learner import Learner
from rl.nets import (
    Critic,
    afterstate_features,
    layout_of,
)
from rl.policy import LearnedPolicy, evaluate_policy, load_policy, shipped_policies
from rl.train import dims_of, train
from tests.rl_common import NAMES, SC, TC, tiny
from uavopt.channel import channel_state
from uavopt.env.actions import decode_actions
from uavopt.env.observe import global_state
from uavopt.rollout import EPISODE_COLUMNS, run_episode

# -- training, resumption, seeding -------------------------------------------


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


@pytest.mark.parametrize(
    "name,observe_all",
    [("han-matd3", False), ("hybrid-han-matd3", False), ("slot-han-matd3", False),
     ("matd3", True)],
)  # fmt: skip
def test_policy_wrapper_sees_what_the_environment_shows(name, observe_all):
    """Slot rewards of run_episode(policy) equal those of the batched environment
    stepped with the same actor on the environment's own observations."""
    cfg = tiny(name, observe_all=observe_all)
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


def test_slot_hybrid_executes_the_slot_solver_at_its_own_flight():
    """allocation="slot": per batch entry, the executed decision is solve_slot's
    (greedy) at the actor's flight; offloading entries of the raw action are ignored."""
    from rl.train import make_env
    from solvers import solve_slot

    cfg = tiny("slot-han-matd3")
    env = make_env(SC, cfg, 3, 5, None)
    env.reset()
    raw = np.random.default_rng(2).uniform(-1, 1, (3, SC.n_uav, dims_of(SC, cfg).env_dim))
    plain = decode_actions(SC, env.state, raw, env.channel, layout_of(SC.n_uav, SC.n_mt, cfg))
    d = env.decode(raw)
    flipped = raw.copy()
    flipped[..., 3:] *= -1  # other offloading and migration scores, the same flight
    d2 = env.decode(flipped)
    for b in range(3):
        flight = (plain.speed[b], plain.heading[b], plain.pitch[b])
        want = solve_slot(SC, env.state.index(b), method="greedy", flight=flight).decision
        for f in dataclasses.fields(want):
            np.testing.assert_array_equal(getattr(d, f.name)[b], getattr(want, f.name))
            np.testing.assert_array_equal(getattr(d2, f.name)[b], getattr(want, f.name))
    # slot_completion="exact": solve_slot's branch and bound at the same flight
    exact = make_env(SC, tiny("slot-han-matd3", slot_completion="exact"), 3, 5, None)
    exact.reset()
    d3 = exact.decode(raw)
    for b in range(3):
        flight = (plain.speed[b], plain.heading[b], plain.pitch[b])
        want = solve_slot(SC, exact.state.index(b), gap=1e-4, flight=flight)
        got = uavopt.evaluate_slot(SC, exact.state.index(b), d3.index(b))
        assert got.cost == pytest.approx(want.cost, rel=1e-12)
        assert want.cost <= uavopt.evaluate_slot(SC, env.state.index(b), d.index(b)).cost + 1e-12


def test_evaluate_slot_completion_only_for_slot_hybrids(capsys):
    for policy in ("kmeans", "han-matd3-calibrated-v1"):
        with pytest.raises(SystemExit):
            _main(["evaluate", "--policy", policy, "--slot-completion", "exact", "--seeds", "0"])
        assert "--slot-completion" in capsys.readouterr().err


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


def test_cli_train_names_set_and_randomized_runs_by_them(tmp_path):
    flags = "--steps 32 --num-envs 4 --warmup 8 --eval-every 32 --eval-seeds 0 --eval-horizon 2"
    out = str(tmp_path / "runs")
    _main(["train", *flags.split(), "--set", "n_mt=7", "--randomize", "n_mt=6:8,f_uav=4e9:6e9",
           "--quiet", "--out", out])  # fmt: skip
    (run,) = (tmp_path / "runs").iterdir()
    assert run.name == ("han-matd3_uavopt-v1+randomized-n_mt=6:8-f_uav=4e+09:6e+09_"
                        "calibrated-v1+n_mt=7_seed0")  # fmt: skip
    pol = load_policy(run / "best.pt")
    assert pol.dims.padded
    assert pol.meta["train"]["randomize"] == {"n_mt": [6, 8], "f_uav": [4e9, 6e9]}
    rows = evaluate_policy(uavopt.load_scenario("calibrated-v1", n_mt=8), pol, [0], horizon=2)
    assert np.isfinite(rows[0]["return"])


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["train", "--steps", "0"], "--steps"),
        (["train", "--device", "tpu"], "--device"),
        (["train", "--eval-seeds", "x"], "--eval-seeds"),
        (["train", "--algo-set", "gamma=x"], "--algo-set"),
        (["train", "--algo-set", "gama=0.9"], "--algo-set"),
        (["train", "--randomize", "n_uav=2:4"], "--randomize"),
        (["train", "--randomize", "n_mt=6"], "--randomize"),
        (["train", "--randomize", "n_mt=6:8"], "--randomize"),  # without the base's M = 10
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


def _hover_states(rng, batch):
    """Random reset states ``(batch,)``, their channel and global state (velocity 0)."""
    st = uavopt.reset(SC, rng, (batch,))
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    return st, ch, global_state(SC, st, ch, np.zeros_like(st.uav_pos))


@pytest.mark.parametrize("flight", ["waypoint", "centroid", "voronoi", "displacement"])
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
    "name",
    [
        "han-matd3-uavopt-v1",
        "taught-han-matd3-uavopt-v1",
        "han-matd3-uavopt-v3",
        "han-matd3-calibrated-v1",
        "slot-han-matd3-calibrated-v1",
        "han-matd3-calibrated-v2",
        "taught-slot-han-matd3-calibrated-v1",
    ],
)
def test_shipped_preset_policies_reproduce_their_recorded_test_episode(name):
    import json
    from importlib import resources

    record = json.loads((resources.files("rl") / "policies" / f"{name}.json").read_text())
    pol = load_policy(name)
    assert pol.cfg.preset == record["preset"] and record["preset"].startswith("uavopt-v")
    ep = record["test"]["episodes"][0]
    # under the process's thread count: the policy acts on one thread itself, as the
    # records were made (benchmarks/rl_curves.py)
    row = evaluate_policy(SC, pol, [ep["seed"]])[0]
    # rel 1e-6, not 1e-9: a 200-slot closed loop carries the float rounding of the
    # machine's CPU kernels (one machine gave 2.6e-8 relative on two of the
    # policies recorded on another); a change of the policy or the physics moves
    # the return by far more
    assert row["return"] == pytest.approx(ep["return"], rel=1e-6)
    assert row["similarity"] == pytest.approx(ep["similarity"], rel=1e-6)


@pytest.mark.parametrize("name", ["han-matd3-calibrated-v2", "slot-han-matd3-calibrated-v1"])
def test_a_policy_episode_does_not_depend_on_the_torch_thread_count(name):
    """The same episode under 1, 2 and 3 intra-op threads, to the last bit (the actor
    acts on one thread: rl.policy.one_cpu_thread), and the count is restored."""
    threads = torch.get_num_threads()
    rows = []
    try:
        for n in (1, 2, 3):
            torch.set_num_threads(n)
            rows.append(evaluate_policy(SC, load_policy(name), [0], horizon=60)[0])
            assert torch.get_num_threads() == n
    finally:
        torch.set_num_threads(threads)
    assert rows[0] == rows[1] == rows[2]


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


def test_demo_altitude_is_in_a_runs_identity_only_with_demonstrations():
    """A run without demonstrations resumes whatever demo_altitude says (v6 runs
    started before uavopt-v6 set it); a taught run does not."""
    from rl.checkpoint import run_identity

    pure = get_config("han-matd3", "uavopt-v6")
    other = dataclasses.replace(pure, demo_altitude=-1.0)
    assert run_identity(pure, SC, 0, TC) == run_identity(other, SC, 0, TC)
    taught = get_config("taught-slot-han-matd3", "uavopt-v6")
    low = dataclasses.replace(taught, demo_altitude=-1.0)
    assert run_identity(taught, SC, 0, TC) != run_identity(low, SC, 0, TC)


def test_removed_fields_load_at_their_off_value_and_are_refused_otherwise(tmp_path):
    cfg = tiny("matd3")
    old = {**cfg.to_dict(), "reward_head": False, "critic_norm": False,
           "decision_features": False}  # fmt: skip
    assert AlgoConfig.from_dict(old) == cfg  # a policy saved before they were removed
    with pytest.raises(ConfigError, match="reward_head"):
        AlgoConfig.from_dict({**old, "reward_head": True})
    # a checkpoint's identity written with them still resumes (rl.checkpoint)
    ident = run_identity(cfg, SC, 0, TC)
    stored = {**ident, "algo": {**ident["algo"], "critic_norm": False}}
    assert with_added_fields(stored, ident, {"algo": AlgoConfig}) == ident
