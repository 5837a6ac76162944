"""Which part of a learned policy loses against k-means: each part replaced in turn.

    python benchmarks/rl_part_swap.py RUN_OR_POLICY [--seeds 1000-1002]

On the episode seeds (calibrated-v1, the scenario's horizon) it rolls the policy
itself, then the policy with one part of every decision replaced: equal shares
(:func:`uavopt.policies.equal_shares`); no migration (and equal shares); the
policy's flight with the k-means hover heuristic's offloading and shares; k-means'
flight with the policy's offloading, migration and shares. Per row: the return,
the share of slots with δ(t) ≥ δ_th, the mean δ(t), the mean UAV altitude [m], the
share of MTs computed locally, the share of tasks migrated, and the mean distance
[m] from an MT to its nearest UAV in the plane.
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from rl.policy import load_policy  # noqa: E402
from rl.train import kmeans_demo  # noqa: E402
from uavopt.io import parse_seeds  # noqa: E402
from uavopt.policies import equal_shares  # noqa: E402


def _flight_of(src, d):
    return dataclasses.replace(d, speed=src.speed, heading=src.heading, pitch=src.pitch)


def _equal(sc, d):
    bw, bw_mig, cpu = equal_shares(sc, d.offload, d.migrate)
    return dataclasses.replace(d, bw=bw, bw_mig=bw_mig, cpu=cpu)


def _no_migration(sc, d):
    return _equal(sc, dataclasses.replace(d, migrate=np.full_like(d.migrate, -1)))


MODES = {
    "policy": lambda sc, dp, dk: dp,
    "policy, equal shares": lambda sc, dp, dk: _equal(sc, dp),
    "policy, no migration": lambda sc, dp, dk: _no_migration(sc, dp),
    "policy's flight, k-means' rest": lambda sc, dp, dk: _flight_of(dp, dk),
    "k-means' flight, policy's rest": lambda sc, dp, dk: _flight_of(dk, dp),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy", help="a run folder, a policy.pt or best.pt, or a shipped name")
    p.add_argument("--seeds", default="1000-1002")
    args = p.parse_args()
    sc = uavopt.load_scenario("calibrated-v1")
    pol = load_policy(args.policy)
    print(f"{args.policy}: flight {pol.cfg.flight}, seeds {args.seeds}")
    print("| decisions | return | sem_ok | δ | z [m] | local | migrated | MT-UAV [m] |")
    print("|---|---|---|---|---|---|---|---|")
    for name, mix in MODES.items():
        ret, ok, sim, z, local, mig, dist = [], [], [], [], [], [], []
        for seed in parse_seeds(args.seeds):
            rng = np.random.default_rng(seed)
            st = uavopt.reset(sc, rng)
            pol.reset()
            total = 0.0
            for _ in range(sc.horizon):
                d = mix(sc, pol(sc, st), kmeans_demo(sc, st)[0])
                z.append(st.uav_pos[:, 2].mean())
                local.append((d.offload < 0).mean())
                mig.append((d.migrate >= 0).mean())
                gap = st.uav_pos[:, None, :2] - st.mt_pos[None, :, :2]
                dist.append(np.linalg.norm(gap, axis=-1).min(0).mean())
                st, m = uavopt.step(sc, st, d, rng)
                total += float(m.reward)
                ok.append(float(m.similarity >= sc.delta_th))
                sim.append(float(m.similarity))
            ret.append(total)
        print(
            f"| {name} | {np.mean(ret):.1f} | {np.mean(ok):.3f} | {np.mean(sim):.3f} | "
            f"{np.mean(z):.0f} | {np.mean(local):.3f} | {np.mean(mig):.2f} | {np.mean(dist):.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
