"""Does a trained critic know what its policy is worth, and which way to fly?

    python benchmarks/rl_critic_check.py RUN_FOLDER [--states 48] [--burn 20]

Loads ``RUN_FOLDER/checkpoint.pt`` (any registered algorithm), drives ``--states``
environments ``--burn`` slots with the deterministic actor to reach states of the
policy's own distribution, and there compares the critic with Monte-Carlo returns
of the same environment (the environment's state and generator restored before each
rollout, so the rollouts share their random numbers):

- ``Q(s, π(s))`` against the discounted return of following π for ``H`` slots
  (``γ^H`` < 1 %): correlation and mean bias;
- flight (waypoint and centroid encodings): the actions with every UAV's flight replaced by
  the k-means target (towards the MTs) and by its mirror image through the UAV
  (away), the rest of π's action kept, then π; the critic's difference
  ``Q(toward) - Q(away)`` against the Monte-Carlo difference.

- offloading: the actions with every UAV's offloading scores replaced by those of
  the k-means heuristic's offloading (each MT to its best-SINR covering UAV) and
  by those of the worst one (each MT covered twice or more to its worst-SINR
  covering UAV), the rest of π's action kept, then π; the critic's difference
  against the Monte-Carlo one (mostly the slot's own reward: offloading has no
  effect on later slots except through the batteries).

- the learned flight: π's action against the same with every UAV's flight replaced by
  the k-means target (the offset encodings' zero offset), the critic's difference
  against the Monte-Carlo one: does the critic know what π's offsets are worth?
- the slot's other decisions: π's action against the same with the offloading,
  migration and shares replaced by the exact per-slot optimum at π's flight
  (:func:`solvers.solve_slot`, the cheapest decision where δ_th is out of reach),
  which migrates and offloads off the best link to balance the UAVs' loads: does
  the critic see the value of that balancing?

The numbers say whether a learner's trouble is its critic (bad values or no sense
of direction) or its actor (a critic that knows, an actor that does not follow).
"""

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from rl.config import AlgoConfig  # noqa: E402
from rl.learner import Learner  # noqa: E402
from rl.train import as_tensors, dims_of, make_env  # noqa: E402


def rollout(env, learner, cfg, dims, first: np.ndarray | None, slots: int, gamma: float):
    """Discounted return ``(B,)`` of ``slots`` slots from the environment's current
    state: ``first`` (actor-space actions) in the first slot if given, then π."""
    out = env.output()
    g = np.zeros(env.batch[0])
    for t in range(slots):
        if t == 0 and first is not None:
            a = torch.as_tensor(first, dtype=torch.float32)
        else:
            a = learner.act(as_tensors(out, cfg, learner.device)["obs"], "exec")
        raw = dims.to_env(a).double().numpy()
        out, reward, _, _, _ = env.step(raw)
        g += gamma**t * np.asarray(reward)[:, 0]
    return g


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="a run folder with checkpoint.pt")
    p.add_argument("--states", type=int, default=48)
    p.add_argument("--burn", type=int, default=20, help="slots of π before the states")
    p.add_argument("--seed", type=int, default=12345)
    args = p.parse_args()
    torch.set_num_threads(1)
    blob = torch.load(Path(args.run) / "checkpoint.pt", weights_only=False)
    ident = blob["identity"]
    cfg = AlgoConfig.from_dict(ident["algo"])
    sc = uavopt.Scenario(**ident["scenario"])
    dims = dims_of(sc, cfg)
    learner = Learner(cfg, dims)
    learner.load_state_dict(blob["learner"])
    horizon = math.ceil(math.log(0.01) / math.log(cfg.gamma))
    env = make_env(sc, cfg, args.states, args.seed, horizon=args.burn + horizon + 2)
    out = env.reset()
    for _ in range(args.burn):
        a = learner.act(as_tensors(out, cfg, learner.device)["obs"], "exec")
        out = env.step(dims.to_env(a).double().numpy())[0]
    cur = as_tensors(out, cfg, learner.device)
    inputs = {k: cur[k] for k in learner.critic_fields}
    saved = env.state_dict()

    def q_of(action: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            q = learner.critic(inputs, torch.as_tensor(action, dtype=torch.float32))
        return (q.amin(-1) if cfg.twin else q[..., 0]).numpy()

    a_pi = learner.act(cur["obs"], "exec").numpy()
    g_pi = rollout(env, learner, cfg, dims, None, horizon, cfg.gamma)
    q_pi = q_of(a_pi)
    print(
        f"{cfg.name} ({cfg.preset}), {blob['learner']['updates']} updates; "
        f"{args.states} states after {args.burn} slots of π; H = {horizon} slots, γ = {cfg.gamma}"
    )
    print(
        f"Q(s, π(s)): mean {q_pi.mean():.3f}; Monte-Carlo return: mean {g_pi.mean():.3f} "
        f"(sd {g_pi.std():.3f}); bias {np.mean(q_pi - g_pi):+.3f}; "
        f"correlation {np.corrcoef(q_pi, g_pi)[0, 1]:.2f}"
    )
    if cfg.flight == "velocity":
        print("flight check: waypoint and centroid encodings only")
        return
    env.load_state_dict(saved)
    # the k-means targets (centroids at z_min) and their mirror images through each UAV
    toward = uavopt.policies.kmeans_target(sc, env.state)
    q = env.state.uav_pos
    away = np.clip(2 * q - toward, [0, 0, sc.z_min], [sc.area_side, sc.area_side, sc.z_max])
    away[..., 2] = sc.z_min  # same altitude: only the direction differs
    # the flight entries of those targets in the run's encoding (encode_decision's
    # target; the rest of the action stays π's)
    kmeans = uavopt.policies.kmeans_hover(sc, env.state)
    a_to, a_away = a_pi.copy(), a_pi.copy()
    a_to[..., :3] = env.encode(kmeans, toward)[..., :3]
    a_away[..., :3] = env.encode(kmeans, away)[..., :3]
    res = {}
    for name, a in (("toward", a_to), ("away", a_away)):
        env.load_state_dict(saved)
        res[name] = (q_of(a), rollout(env, learner, cfg, dims, a, horizon, cfg.gamma))
    _compare("flight toward the k-means targets minus away", res["toward"], res["away"])

    # offloading: best-SINR covering UAV (k-means') against the worst-SINR one
    env.load_state_dict(saved)
    st = env.state
    ch = uavopt.channel_state(sc, st.uav_pos, st.mt_pos)
    sinr = np.where(ch.cover, ch.sinr, np.inf)
    worst = np.where(kmeans.offload >= 0, np.argmin(sinr, axis=-2), -1)
    bw, bw_mig, cpu = uavopt.policies.equal_shares(sc, worst, np.full_like(worst, -1))
    bad = dataclasses.replace(kmeans, offload=worst, bw=bw, bw_mig=bw_mig, cpu=cpu)
    off = slice(3, 3 + sc.n_mt)
    a_best, a_worst = a_pi.copy(), a_pi.copy()
    a_best[..., off] = env.encode(kmeans)[..., off]
    a_worst[..., off] = env.encode(bad)[..., off]
    for name, a in (("best", a_best), ("worst", a_worst)):
        env.load_state_dict(saved)
        res[name] = (q_of(a), rollout(env, learner, cfg, dims, a, horizon, cfg.gamma))
    _compare("offloading to the best-SINR UAV minus the worst", res["best"], res["worst"])

    # the learned flight against the k-means target (π's flight minus k-means')
    env.load_state_dict(saved)
    res["pi"] = (q_pi, g_pi)
    _compare("π's flight minus the k-means target's (the rest π's)", res["pi"], res["toward"])

    # the exact per-slot decision at π's flight against π's own offloading,
    # migration and shares
    if dims.act_dim != env.layout.dim:
        print("exact-slot check: needs the shares in the actor's action (no allocation)")
        return
    from solvers import solve_slot
    from uavopt.env.actions import decode_actions

    st = env.state
    d_pi = decode_actions(sc, st, dims.to_env(torch.as_tensor(a_pi)).double().numpy(),
                          env.channel, env.layout)  # fmt: skip
    rows = []
    for i in range(args.states):
        di = d_pi.index(i)
        sol = solve_slot(sc, st.index(i), flight=(di.speed, di.heading, di.pitch), gap=1e-4)
        rows.append(sol.decision)
    exact = type(d_pi).stack(rows)
    a_exact = a_pi.copy()
    a_exact[..., 3:] = env.encode(exact)[..., 3:]
    env.load_state_dict(saved)
    res["exact"] = (q_of(a_exact), rollout(env, learner, cfg, dims, a_exact, horizon, cfg.gamma))
    mig = float((exact.migrate >= 0).mean())
    print(f"exact slot decisions at π's flight: {mig:.1%} of tasks migrated "
          f"(π: {float((d_pi.migrate >= 0).mean()):.1%})")  # fmt: skip
    _compare("the exact slot decision minus π's (π's flight)", res["exact"], res["pi"])


def _compare(what: str, a: tuple, b: tuple) -> None:
    """Print the critic's and the Monte-Carlo difference of two one-slot actions."""
    dq, dg = a[0] - b[0], a[1] - b[1]
    print(
        f"{what} (one slot, then π): "
        f"Monte-Carlo {dg.mean():+.3f} ± {dg.std():.3f}, critic {dq.mean():+.3f} "
        f"± {dq.std():.3f}, correlation {np.corrcoef(dq, dg)[0, 1]:.2f}, "
        f"sign agreement {np.mean(np.sign(dq) == np.sign(dg)):.2f}"
    )


if __name__ == "__main__":
    main()
