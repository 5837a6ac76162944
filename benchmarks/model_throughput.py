"""Slots per second of ``uavopt.step`` against the loop-per-entity reference.

    python benchmarks/model_throughput.py [--scenario calibrated-v1] [--seconds 2]

Paper scale (N = 3, M = 10 in both presets). The vectorised ``step`` runs at batch
1, 64, 1024, 4096 and 16384 on decisions of the k-means hover policy with a third of the
offloaded tasks migrated to another UAV (so the migration path is exercised); the
reference (tests/reference.py: plain Python loops over UAVs and MTs) runs the same
slot one entry at a time, in the same process. ``numpy`` is the default backend;
``numpy`` runs ``step`` as it runs by default (on 2 threads from
``uavopt.slot.THREAD_MIN_ROWS`` rows on), ``numpy-1t`` with ``threads=1``;
``torch-cpu`` is the same code on float64 tensors (``--device cuda`` adds a GPU
column when one is there). Each figure is the best of 3 repeats; the ratio columns
divide by the reference's slots/s.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from benchmarks._timing import best_rate  # noqa: E402
from tests import reference as ref  # noqa: E402
from uavopt import policies  # noqa: E402


def random_decision(sc, state, rng):
    dec = policies.kmeans_hover(sc, state)
    off = dec.offload >= 0
    other = (dec.offload + rng.integers(1, sc.n_uav, dec.offload.shape)) % sc.n_uav
    migrate = np.where(off & (rng.random(off.shape) < 1 / 3), other, -1)
    bw, bw_mig, cpu = policies.equal_shares(sc, dec.offload, migrate)
    return dec.replace(migrate=migrate, bw=bw, bw_mig=bw_mig, cpu=cpu)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="calibrated-v1")
    p.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    p.add_argument("--device", action="append", default=[], help="extra torch device")
    args = p.parse_args()
    sc = uavopt.load_scenario(args.scenario)
    rng = np.random.default_rng(0)

    state1 = uavopt.reset(sc, rng)
    dec1 = random_decision(sc, state1, rng)

    def ref_step():
        ref.evaluate(sc, state1, dec1)
        w_v, w_h = rng.standard_normal(sc.n_mt), rng.standard_normal(sc.n_mt)
        ref.move_mts(sc, state1, w_v, w_h)
        rng.uniform(sc.task_bits_min, sc.task_bits_max, sc.n_mt)

    ref_rate = best_rate(ref_step, args.seconds)
    backends: list[str | None] = [None]
    try:
        import torch  # noqa: F401

        backends += ["cpu", *args.device]
    except ImportError:
        pass
    # (label, backend, threads): numpy as step runs it by default, numpy on one
    # thread, then torch
    runs: list[tuple[str, str | None, int | None]] = [("numpy", None, None), ("numpy-1t", None, 1)]
    runs += [(f"torch-{b}", b, None) for b in backends[1:]]
    print(f"scenario {sc.name}: N = {sc.n_uav}, M = {sc.n_mt}; reference {ref_rate:,.0f} slots/s")
    print(
        f"numpy: step's default threads (uavopt.slot.default_threads: "
        f"{uavopt.slot.default_threads(4096)} at batch 4096); numpy-1t: threads=1"
    )
    head = "".join(f"{n + ' slots/s':>20}{'x ref':>8}" for n, _, _ in runs)
    print(f"{'batch':>6}{head}")
    for batch in [1, 64, 1024, 4096, 16384]:
        state = uavopt.reset(sc, rng, (batch,))
        dec = random_decision(sc, state, rng)
        cells = ""
        for _, b, threads in runs:
            s_b, d_b = state.to(b), dec.to(b)

            def one(s=s_b, d=d_b, th=threads):
                uavopt.step(sc, s, d, rng, threads=th)

            rate = best_rate(one, args.seconds, batch)
            cells += f"{rate:20,.0f}{rate / ref_rate:8.1f}"
        print(f"{batch:>6}{cells}")


if __name__ == "__main__":
    main()
