"""Learners (rl/): shapes, CTDE locality, relaxed gradients, ablations, training,
resumption, seeding, the policy wrapper and the CLI. Everything is tiny."""

import csv
import dataclasses

import numpy as np
import pytest
import torch

import uavopt
from rl.config import ALGORITHMS, AlgoConfig, ConfigError, get_config
from rl.han import HANEncoder, Neighbourhood, global_neighbourhood, local_neighbourhood
from rl.learner import Learner
from rl.nets import GRAPH_FIELDS, Actor, Critic, squash
from rl.policy import LearnedPolicy, evaluate_policy, load_policy, shipped_policies
from rl.train import TrainConfig, dims_of, train
from uavopt.channel import channel_state
from uavopt.env.actions import relaxed_actions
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


def test_bad_config_values_name_the_key():
    with pytest.raises(ConfigError, match="gamma"):
        get_config("han-matd3", gamma=1.5)
    with pytest.raises(ConfigError, match="unknown config keys"):
        get_config("han-matd3", gama=0.9)
    with pytest.raises(ConfigError, match="unknown algorithm"):
        get_config("ppo")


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


def test_resumed_run_matches_an_uninterrupted_one(tmp_path):
    cfg = tiny("han-matd3")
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
    run = tmp_path / "runs" / "maddpg_calibrated-v1_seed0"
    assert (run / "policy.pt").exists() and (run / "eval.csv").exists()
    ev, sim = str(tmp_path / "ev"), str(tmp_path / "sim")
    _main(["evaluate", "--policy", str(run), *"--seeds 0-1 --horizon 2".split(), "--out", ev])
    _main(["simulate", *"--policy greedy --seeds 0 --horizon 2 --quiet".split(), "--out", sim])
    head = lambda p: next(csv.reader(open(p)))  # noqa: E731
    learned = head(tmp_path / "ev" / f"calibrated-v1_{run.name}.csv")
    assert learned == head(tmp_path / "sim" / "calibrated-v1_greedy.csv")
    assert "latency" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["train", "--steps", "0"], "--steps"),
        (["train", "--device", "tpu"], "--device"),
        (["train", "--eval-seeds", "x"], "--eval-seeds"),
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
