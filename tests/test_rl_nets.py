"""Learner networks (rl/nets.py, rl/han.py, rl/learner.py): shapes, CTDE locality,
relaxed gradients, the HAN against its textbook equations, ablations, the update
against its straightforward form. Everything is tiny."""

import dataclasses

import numpy as np
import pytest
import torch

import uavopt
from rl.han import (
    EGO_DIMS,
    GRAPH_DIMS,
    HANEncoder,
    Neighbourhood,
    global_neighbourhood,
    local_neighbourhood,
)
from rl.learner import Learner
from rl.nets import (
    GRAPH_FIELDS,
    Actor,
    Critic,
    afterstate_features,
    bc_loss,
    squash,
)
from rl.train import dims_of
from tests.rl_common import NAMES, SC, inputs, random_batch, tiny
from uavopt.channel import channel_state
from uavopt.env.actions import relaxed_actions
from uavopt.env.observe import HeteroGraph, observe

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


@pytest.mark.parametrize("name", ["matd3", "masac", "han-matd3"])
@pytest.mark.parametrize("share", [False, True])
@pytest.mark.parametrize("allocation", [None, "kkt"])
def test_per_mt_head_puts_each_mts_entries_in_the_action_layout(name, share, allocation):
    """With ``mt_head``, MT m's offloading score, migration logits and shares are the
    shared per-MT MLP of the context and MT m's observation block, written out here
    with the ActionLayout's slices; the flight is the flat head's."""
    from uavopt.env.actions import ActionLayout
    from uavopt.env.observe import OBS_MT_FEATURES

    cfg = tiny(name, share_params=share, mt_head=8, allocation=allocation)
    dims = dims_of(SC, cfg)
    actor = Actor(cfg, dims)
    obs = inputs((3,))["obs"]
    pre = actor(obs)
    halves = 2 if cfg.update == "sac" else 1
    assert pre.shape == (3, SC.n_uav, halves * dims.act_dim)
    n, m = SC.n_uav, SC.n_mt
    x = obs
    if actor.enc is not None:
        from rl.han import local_neighbourhood

        x = actor.enc(local_neighbourhood(obs, n, m)).squeeze(-2)
        x = torch.cat([x, obs], -1) if cfg.networks.han_skip else x
    if share:
        x = torch.cat([x, torch.eye(n).expand(3, -1, -1)], -1)
    flat = actor.head(x)
    ctx = flat[..., 3 * halves :]
    k = len(OBS_MT_FEATURES)
    sl = ActionLayout(n, m).slices
    for i in range(n):
        for mt in range(m):
            block = obs[:, i, dims.obs_dim - k * m + k * mt : dims.obs_dim - k * m + k * (mt + 1)]
            g = 0 if share else i
            h = torch.cat([ctx[:, i], block], -1)
            layers = list(zip(actor.mt_head.weights, actor.mt_head.biases, strict=True))
            for li, (w, b) in enumerate(layers):
                h = h @ w[g] + b[g]
                if li < len(layers) - 1:
                    h = h.relu()
            for half in range(halves):
                got = pre[:, i, half * dims.act_dim : (half + 1) * dims.act_dim]
                want = h[:, half * (h.shape[-1] // halves) : (half + 1) * (h.shape[-1] // halves)]
                torch.testing.assert_close(got[:, sl["offload"]][:, mt], want[:, 0])
                mig = got[:, sl["migrate"]].reshape(3, m, n)[:, mt]
                torch.testing.assert_close(mig, want[:, 1 : 1 + n])
                if allocation is None:
                    for j, key in enumerate(("bw", "bw_mig", "cpu")):
                        torch.testing.assert_close(got[:, sl[key]][:, mt], want[:, 1 + n + j])
                torch.testing.assert_close(got[:, :3], flat[:, i, 3 * half : 3 * half + 3])


def test_per_mt_head_is_refused_below_zero():
    from rl.config import ConfigError

    with pytest.raises(ConfigError, match="mt_head must be >= 0"):
        tiny("matd3", mt_head=-1)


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
    """The textbook equations, one target, one meta-path and one head at a time, for
    every variant: ``"full"`` (two meta-paths, semantic attention), ``"no-fusion"``
    (the two paths averaged, β = 1/2) and ``"no-het"`` (one path over every
    neighbour, node and edge features zero-padded to common widths, one projection).
    Returns the embeddings ``(B, T, D)`` and β ``(B, P)``."""
    act = torch.nn.functional
    pad = HANEncoder._pad
    b, t = nb.self_x.shape[:2]
    if enc.variant == "no-het":
        w, ew = enc.node_width, enc.edge_width
        proj_self = enc.proj
        self_x = pad(nb.self_x, w)
        paths = [("all", enc.proj,
                  torch.cat([pad(nb.uav_x, w), pad(nb.mt_x, w)], dim=-2),
                  torch.cat([pad(nb.uav_e, ew), pad(nb.mt_e, ew)], dim=-2),
                  torch.cat([nb.uav_mask, nb.mt_mask], dim=-1))]  # fmt: skip
    else:
        proj_self, self_x = enc.proj_self, nb.self_x
        paths = [("uu", enc.proj_uav, nb.uav_x, nb.uav_e, nb.uav_mask),
                 ("mu", enc.proj_mt, nb.mt_x, nb.mt_e, nb.mt_mask)]  # fmt: skip
    out = torch.zeros(b, t, enc.dim)
    betas = torch.zeros(b, len(paths))
    for i in range(b):
        zs = []
        for path, proj, x, e, mask in paths:
            att = enc.paths[path]
            z_path = []
            for k in range(t):
                hi = proj_self(self_x[i, k])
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
                        scores.append(act.leaky_relu(s, 0.2))
                        vals.append(hj[sl] + gj[sl])
                    own = att.a_src[hh] @ hi[sl] + att.a_dst[hh] @ hi[sl]
                    scores.append(act.leaky_relu(own, 0.2))
                    vals.append(hi[sl])
                    w = torch.softmax(torch.stack(scores), 0)
                    heads.append((w[:, None] * torch.stack(vals)).sum(0))
                z_path.append(act.elu(torch.cat(heads)))
            zs.append(torch.stack(z_path))
        zs = torch.stack(zs)  # (P, T, D)
        if enc.variant == "full":
            w = torch.stack([(torch.tanh(enc.sem(zs[p])) @ enc.q).mean() for p in range(2)])
            beta = torch.softmax(w, 0)
        else:
            beta = torch.full((len(paths),), 1.0 / len(paths))
        betas[i] = beta
        for k in range(t):
            out[i, k] = sum(beta[p] * zs[p, k] for p in range(len(paths)))
            out[i, k] = out[i, k] + proj_self(self_x[i, k])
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
@pytest.mark.parametrize("dim, heads", [(16, 4), (12, 3)])
def test_batched_han_equals_the_textbook_in_every_variant(variant, graph, dim, heads):
    """The batched encoder (every meta-path and head at once) gives the textbook's
    embeddings, semantic weights and parameter gradients, on the global and the ego
    graphs, with their own masks and with random ones (targets with no neighbour)."""
    torch.manual_seed(1)
    x = inputs((2,), seed=2)
    if graph == "global":
        enc = HANEncoder(*GRAPH_DIMS, dim=dim, heads=heads, variant=variant)
        nb = global_neighbourhood(HeteroGraph(*(x[k] for k in GRAPH_FIELDS)))
    else:
        enc = HANEncoder(*EGO_DIMS, dim=dim, heads=heads, variant=variant)
        nb = local_neighbourhood(x["obs"], SC.n_uav, SC.n_mt)
        nb = Neighbourhood(*(v.flatten(0, 1) for v in nb))  # (B N, 1, ...): one target each
    for case in (nb, _random_masks(nb, 3)):
        out, att = enc(case, return_attention=True)
        ref, beta = _reference_han(enc, case)
        torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(att["semantic"].reshape(beta.shape), beta, atol=1e-6, rtol=1e-5)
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


def test_batched_han_keeps_the_batch_shape():
    enc = HANEncoder(8, 8, 3, 5, 5, dim=8, heads=2)
    x = inputs((3, 2))
    nb = global_neighbourhood(HeteroGraph(*(x[k] for k in GRAPH_FIELDS)))
    out, att = enc(nb, return_attention=True)
    assert out.shape == (3, 2, SC.n_uav, 8) and att["semantic"].shape == (3, 2, 2)
    # the same as the flat batch, entry by entry
    flat = Neighbourhood(*(v.flatten(0, 1) for v in nb))
    torch.testing.assert_close(out.flatten(0, 1), enc(flat), atol=1e-6, rtol=1e-6)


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
        y = b["reward"] + cfg.learning.gamma * (1.0 - b["terminated"]) * q2
    q = lr.critic(ci, b["action"])
    critic_loss = (q - y.unsqueeze(-1)).pow(2).mean(0).sum()
    lr.critic_opt.zero_grad(set_to_none=True)
    critic_loss.backward()
    lr.critic_opt.step()
    lr.updates += 1
    out = {"critic_loss": critic_loss.detach(), "q": q.detach().mean()}
    if lr.updates % cfg.learning.policy_delay:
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
    if cfg.demos.bc_weight > 0:  # TD3+BC, the BC term written out on the flagged rows
        w = cfg.demos.bc_weight
        if cfg.demos.bc_decay:
            w *= max(0.0, 1 - (lr.updates // cfg.learning.policy_delay) / cfg.demos.bc_decay)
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
    if cfg.update == "sac" and cfg.learning.learn_alpha:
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
            torch._foreach_lerp_(list(tgt.parameters()), list(src.parameters()), cfg.learning.tau)
    return out


@pytest.mark.parametrize("name", NAMES)
def test_update_equals_its_straightforward_form(name):
    """Learner.update (packed inputs, encoder without gradient in the actor step, Q1
    alone for TD3, gradients for the actor only, fused Adam) moves every network
    as the straightforward update with plain Adam does."""
    cfg = tiny(name, batch_size=32)
    dims = dims_of(SC, cfg)
    fast, ref = Learner(cfg, dims, seed=7), Learner(cfg, dims, seed=7)
    ref.actor_opt = torch.optim.Adam(ref.actor.parameters(), lr=cfg.learning.actor_lr)
    ref.critic_opt = torch.optim.Adam(ref.critic.parameters(), lr=cfg.learning.critic_lr)
    # Adam's step on an entry whose gradient is ~0 is ±lr by the gradient's sign, so a
    # last-bit difference between the two forms (kernels differ by CPU) flips it; an
    # eps above such gradients makes the step continuous in them, and still lr-sized
    # where the gradient is not negligible
    for opt in (fast.actor_opt, fast.critic_opt, ref.actor_opt, ref.critic_opt):
        for group in opt.param_groups:
            group["eps"] = 1e-6
    for step in range(4):
        b = random_batch(cfg, 32, step)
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
    if cfg.networks.afterstate:  # the geometry after the move, between embedding and action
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


def test_offload_scale_reaches_the_relaxed_decoding_only():
    """The config's offload scale is the layout's (the relaxed softmax); the executed
    offloading, the scores' argmax, does not depend on it."""
    from rl.nets import layout_of
    from uavopt.env.actions import decode_actions

    sharp, soft = tiny("matd3", offload_scale=16.0), tiny("matd3")
    la, lb = layout_of(SC.n_uav, SC.n_mt, sharp), layout_of(SC.n_uav, SC.n_mt, soft)
    assert la.offload_scale == 16.0 and lb.offload_scale == 4.0
    st = uavopt.reset(SC, np.random.default_rng(1), (4,))
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    raw = np.random.default_rng(2).uniform(-1, 1, (4, SC.n_uav, la.dim))
    np.testing.assert_array_equal(
        decode_actions(SC, st, raw, ch, la).offload, decode_actions(SC, st, raw, ch, lb).offload
    )
    ta = relaxed_actions(SC, st, torch.as_tensor(raw), ch, tau=1.0, layout=la)
    tb = relaxed_actions(SC, st, torch.as_tensor(raw), ch, tau=1.0, layout=lb)
    assert not torch.allclose(ta.execute, tb.execute)


def test_a_stacked_mlp_needs_a_hidden_layer():
    from rl.nets import StackedMLP

    with pytest.raises(ValueError, match="layers must be >= 1"):
        StackedMLP(2, 4, 8, 0, 1)


def test_attend_all_attends_to_every_observed_mt_and_needs_han_with_observe_all():
    """``attend_all``: the HAN actor's MT edges are every MT of an ``observe_all``
    observation, not only the covered ones; the covered ones stay as they were, and
    the actor's output changes only where some MT is uncovered."""
    from rl.config import ConfigError

    rng = np.random.default_rng(4)
    st = uavopt.reset(SC, rng, (3,))
    ch = channel_state(SC, st.uav_pos, st.mt_pos)
    vel = np.zeros(st.uav_pos.shape)
    obs = torch.as_tensor(np.asarray(observe(SC, st, ch, vel, True))).float()
    covered = local_neighbourhood(obs, SC.n_uav, SC.n_mt).mt_mask
    every = local_neighbourhood(obs, SC.n_uav, SC.n_mt, attend_all=True).mt_mask
    assert bool(every.all()) and bool((every >= covered).all())
    assert not bool(covered.all())  # some MT is out of some UAV's reach here
    # the local observation (uncovered blocks empty): attend_all adds no edge
    local = torch.as_tensor(np.asarray(observe(SC, st, ch, vel))).float()
    assert torch.equal(local_neighbourhood(local, SC.n_uav, SC.n_mt, True).mt_mask,
                       local_neighbourhood(local, SC.n_uav, SC.n_mt).mt_mask)  # fmt: skip
    base = tiny("han-matd3", observe_all=True)
    dims = dims_of(SC, base)
    torch.manual_seed(0)
    plain = Actor(base, dims)
    wide = Actor(dataclasses.replace(base, attend_all=True), dims)
    wide.load_state_dict(plain.state_dict())  # the same weights
    assert not torch.allclose(plain(obs), wide(obs))
    for bad in ({"encoder": "mlp", "observe_all": True}, {"observe_all": False}):
        with pytest.raises(ConfigError, match="attend_all"):
            tiny("han-matd3", **{**bad, "attend_all": True})


@pytest.mark.parametrize("name", ["matd3", "masac", "han-matd3", "mappo"])
@pytest.mark.parametrize("mt_head", [0, 8])
@pytest.mark.parametrize("share", [False, True])
def test_flight_on_positions_reads_only_the_geometry(name, mt_head, share):
    """With ``flight_inputs="positions"`` the flight entries (SAC: of the means and of
    the log-stds) are the flight head's on the geometry columns, whatever the tasks,
    gains, P_LoS and velocities; every other entry is the ordinary actor's."""
    from rl.nets import position_columns
    from uavopt.env.observe import OBS_MT_FEATURES, UAV_FEATURES

    cfg = tiny(name, flight_inputs="positions", mt_head=mt_head, share_params=share)
    base = tiny(name, mt_head=mt_head, share_params=share)
    dims = dims_of(SC, cfg)
    torch.manual_seed(0)
    actor = Actor(cfg, dims)
    plain = Actor(base, dims)
    plain.load_state_dict(actor.state_dict(), strict=False)  # the shared heads
    obs = inputs((4,))["obs"]
    pre, ref = actor(obs), plain(obs)
    act = dims.act_dim
    flight = [0, 1, 2] + ([act, act + 1, act + 2] if cfg.update == "sac" else [])
    rest = [j for j in range(pre.shape[-1]) if j not in flight]
    torch.testing.assert_close(pre[..., rest], ref[..., rest])
    assert not torch.allclose(pre[..., flight], ref[..., flight])
    # the flight ignores every non-geometry entry ...
    cols = set(position_columns(dims).tolist())
    other = torch.tensor([j for j in range(dims.obs_dim) if j not in cols])
    noisy = obs.clone()
    noisy[..., other] += torch.randn(noisy[..., other].shape)
    torch.testing.assert_close(actor(noisy)[..., flight], pre[..., flight])
    # ... and reads the geometry: the columns are the ones named
    u = len(UAV_FEATURES)
    assert not {UAV_FEATURES.index(f) for f in ("vx", "vy", "vz")} & cols
    k = len(OBS_MT_FEATURES)
    start = dims.obs_dim - k * SC.n_mt
    for m in range(SC.n_mt):
        for f in ("task", "gain", "p_los"):
            assert start + m * k + OBS_MT_FEATURES.index(f) not in cols
        for f in ("mask", "dx", "dy", "dz"):
            assert start + m * k + OBS_MT_FEATURES.index(f) in cols
    assert {0, 1, 2, UAV_FEATURES.index("battery")} <= cols and u - 1 not in cols
    moved = obs.clone()
    moved[..., start + OBS_MT_FEATURES.index("dx")] += 0.5
    assert not torch.allclose(actor(moved)[..., flight], pre[..., flight])


def test_flight_inputs_are_checked():
    from rl.config import ConfigError

    with pytest.raises(ConfigError, match="flight_inputs"):
        tiny("matd3", flight_inputs="tasks")
