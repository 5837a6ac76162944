"""What the learners' action priors are worth on calibrated-v1 before any learning.

    python benchmarks/action_priors.py [--seeds 1000-1002] [--slots 20]

1. Flight encodings at their zero offset (a = (0, 0, -1): no offset, lowest
   altitude) in every slot, with the k-means hover heuristic's offloading and
   shares, beside k-means itself: ``"voronoi"`` (the centroid of the MTs nearest to
   the UAV: one Lloyd step per slot), ``"kmeans"`` (the UAV's converged k-means
   centroid) and ``"centroid"`` (the centroid of the MTs the UAV covers). Return,
   share of slots with δ(t) ≥ δ_th, collisions.
2. Shares: k-means' decisions with the exact KKT shares of
   :func:`solvers.allocate` instead of equal ones (what learned shares could gain).
3. What offloading is worth within a slot: along k-means trajectories, the slot's
   reward with k-means' offloading (each MT to its best-SINR covering UAV) minus
   the reward with each MT covered twice or more sent to its worst-SINR one (equal
   shares both): the mean, the median, and the share of slots where the semantic
   penalty differs (δ(t) on different sides of δ_th).
4. The local option: on ``--slots`` states along k-means trajectories (episode
   seeds 0 and 1, every sixth slot), how many MTs that some UAV covers the slot
   optimum (:func:`solvers.solve_slot`, hover flight) computes locally: the evidence
   for a ``local_score`` below 0.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from rl.train import kmeans_demo  # noqa: E402
from uavopt.env import ActionLayout, BatchedEnv  # noqa: E402
from uavopt.env.actions import flight_target  # noqa: E402
from uavopt.io import parse_seeds  # noqa: E402


def episode(sc, seed, decide):
    """One episode in the environment of ``decide(state) -> (decision, flight target)``:
    (return, per-slot δ(t) ≥ δ_th, collisions)."""
    env = BatchedEnv(sc, num_envs=None, seed=seed)
    env.reset(seed)
    total, ok, coll = 0.0, [], 0
    for _ in range(sc.horizon):
        _, r, _, _, info = env.step(env.encode(*decide(env.state)))
        total += float(np.asarray(r)[0])
        ok.append(float(info["metrics"].similarity >= sc.delta_th))
        coll += int(info["metrics"].violations["collision"])
    return total, ok, coll


def flights(sc, seeds):
    print("| flight | return | sem_ok | collisions |")
    print("|---|---|---|---|")
    for name, encoding in (("k-means heuristic", None), ("voronoi", "voronoi"),
                           ("kmeans", "kmeans"), ("centroid", "centroid")):  # fmt: skip

        def decide(st, encoding=encoding):
            decision, target = kmeans_demo(sc, st)
            if encoding is not None:
                zero = np.tile([0.0, 0.0, -1.0], (sc.n_uav, 1))
                layout = ActionLayout(sc.n_uav, sc.n_mt, flight=encoding)
                cover = uavopt.channel_state(sc, st.uav_pos, st.mt_pos).cover
                target = flight_target(sc, layout, st.uav_pos, st.mt_pos, cover, zero)
            return decision, target

        runs = [episode(sc, seed, decide) for seed in seeds]
        ret = np.mean([r[0] for r in runs])
        ok = np.mean([x for r in runs for x in r[1]])
        print(f"| {name} | {ret:.1f} | {ok:.3f} | {sum(r[2] for r in runs)} |", flush=True)


def kkt_shares(sc, seeds):
    import dataclasses

    from solvers import allocate

    for name in ("equal", "kkt"):

        def decide(st, name=name):
            d, target = kmeans_demo(sc, st)
            if name == "kkt":
                k = allocate(sc, st, d.offload, d.migrate).decision
                d = dataclasses.replace(k, speed=d.speed, heading=d.heading, pitch=d.pitch)
            return d, target

        ret = np.mean([episode(sc, seed, decide)[0] for seed in seeds])
        print(f"k-means with {name} shares: return {ret:.1f}", flush=True)


def offloading_worth(sc, seeds):
    import dataclasses

    from uavopt.policies import equal_shares

    diff, crossed = [], []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        st = uavopt.reset(sc, rng)
        for _ in range(sc.horizon):
            best = uavopt.policies.kmeans_hover(sc, st)
            ch = uavopt.channel_state(sc, st.uav_pos, st.mt_pos)
            sinr = np.where(ch.cover, ch.sinr, np.inf)
            worst = np.where(best.offload >= 0, np.argmin(sinr, axis=-2), -1)
            bw, bw_mig, cpu = equal_shares(sc, worst, np.full_like(worst, -1))
            bad = dataclasses.replace(best, offload=worst, bw=bw, bw_mig=bw_mig, cpu=cpu)
            m_best, m_bad = uavopt.evaluate_slot(sc, st, best), uavopt.evaluate_slot(sc, st, bad)
            diff.append(float(m_best.reward - m_bad.reward))
            crossed.append(float(m_best.penalty != m_bad.penalty))
            st, _ = uavopt.step(sc, st, best, rng)
    d = np.array(diff)
    print(
        f"slot reward, best- minus worst-SINR offloading: mean {d.mean():+.4f}, median "
        f"{np.median(d):+.4f}, penalty differs in {np.mean(crossed):.3f} of {len(d)} slots; "
        f"mean where it does not {d[np.array(crossed) == 0].mean():+.4f}"
    )


def local_option(sc, slots):
    from solvers import solve_slot

    local = covered = seen = 0
    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        st = uavopt.reset(sc, rng)
        for t in range(6 * ((slots + 1) // 2)):
            if t % 6 == 5 and seen < slots:
                sol = solve_slot(sc, st, time_limit=20)
                cov = uavopt.channel_state(sc, st.uav_pos, st.mt_pos).cover.any(0)
                local += int(((sol.decision.offload < 0) & cov).sum())
                covered += int(cov.sum())
                seen += 1
            st, _ = uavopt.step(sc, st, uavopt.policies.kmeans_hover(sc, st), rng)
    print(f"slot optimum on {seen} slots: {local} of {covered} covered MTs computed locally")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="1000-1002")
    p.add_argument("--slots", type=int, default=20)
    args = p.parse_args()
    sc = uavopt.load_scenario("calibrated-v1")
    flights(sc, parse_seeds(args.seeds))
    kkt_shares(sc, parse_seeds(args.seeds))
    offloading_worth(sc, parse_seeds(args.seeds))
    local_option(sc, args.slots)


if __name__ == "__main__":
    main()
