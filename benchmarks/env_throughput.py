"""Agent-steps per second of the environments with random actions, graph built each step.

    python benchmarks/env_throughput.py [--scenario calibrated-v1] [--seconds 2]

Paper scale (N = 3 agents, M = 10). One env step = decode the raw actions, run
``uavopt.step``, build the observations, the global state and the heterogeneous
graph. The batched environment runs at B = 1, 64 and 1024 on numpy and on
torch-cpu tensors (``--device cuda`` adds a GPU column); the PettingZoo environment
steps one scenario through its dict API. Random actions are drawn before timing.
Each figure is the best of 3 repeats.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._timing import best_rate
from uavopt.backend import to_backend
from uavopt.env import BatchedEnv, UavSemComEnv


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="calibrated-v1")
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--device", action="append", default=[], help="extra torch device")
    args = p.parse_args()
    rng = np.random.default_rng(0)
    devices = [None, "cpu", *args.device]
    print(f"{'environment':<28}{'env-steps/s':>14}{'agent-steps/s':>16}")
    for device in devices:
        for b in [1, 64, 1024]:
            env = BatchedEnv(args.scenario, num_envs=b, seed=0, device=device)
            env.reset()
            n = env.n_agents
            pool = [to_backend(rng.uniform(-1, 1, (b, n, env.layout.dim)), device)
                    for _ in range(8)]  # fmt: skip
            counter = iter(range(10**12))
            rate = best_rate(
                lambda e=env, pl=pool, c=counter: e.step(pl[next(c) % 8]), args.seconds
            )
            name = f"batched B={b} ({'numpy' if device is None else 'torch-' + device})"
            print(f"{name:<28}{rate * b:14,.0f}{rate * b * n:16,.0f}")
    env = UavSemComEnv(args.scenario)
    env.reset(seed=0)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    for s in spaces.values():
        s.seed(0)
    pool = [{a: s.sample() for a, s in spaces.items()} for _ in range(8)]
    it = iter(range(10**12))

    def pz_step():
        if not env.agents:
            env.reset()
        env.step(pool[next(it) % 8])

    rate = best_rate(pz_step, args.seconds)
    n = len(env.possible_agents)
    print(f"{'PettingZoo parallel (numpy)':<28}{rate:14,.0f}{rate * n:16,.0f}")


if __name__ == "__main__":
    main()
