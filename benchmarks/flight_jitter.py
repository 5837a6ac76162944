"""What moves a learned policy's waypoint from one slot to the next.

    python benchmarks/flight_jitter.py --policy RUN/policy.pt --seeds 5000-5004 --horizon 200

Plays the policy's own episodes and, at every slot, reads its flight action (the
waypoint entries x, y, z of the raw action in [-1, 1]) three ways: as it acts, with
the slot's task sizes redrawn from the scenario's distribution (the same positions,
batteries and velocities), and with the velocities it observes set to zero. The
change between consecutive slots is then set beside the change each of the slot's
own inputs makes at a fixed slot. The channel is a function of the positions (no
fading draw), so what is left of the slot-to-slot change is the positions: the
UAVs' own moves and the MTs'. Metres: the x, y entries times L / 2, for the waypoint
flight encoding (it maps [-1, 1] to the area); other encodings read the raw units.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import uavopt
from uavopt.env.observe import observe


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def jitter(sc, pol, seed: int, horizon: int) -> dict[str, float]:
    """Mean |Δ| of the flight action between slots, and at fixed slots with the
    tasks redrawn and with the velocities zeroed, over one episode."""
    from rl.policy import set_shares
    from uavopt.env.actions import decode_actions, slice_actions
    from uavopt.env.observe import pad_obs

    rng, draws = np.random.default_rng(seed), np.random.default_rng(seed + 10**6)
    state = uavopt.reset(sc, rng)  # one generator for the episode, as run_episode
    if callable(getattr(pol, "reset", None)):
        pol.reset()

    def seen(st, ch, vel):  # the observation as the policy reads it
        obs = observe(sc, st, ch, vel, pol.cfg.encoding.observe_all)
        return pad_obs(obs, sc.n_mt, pol.dims.n_mt) if pol.dims.padded else obs

    flights, tasks, vels = [], [], []
    prev = None
    for _ in range(horizon):
        obs, ch = pol.observation(sc, state)
        vel = np.zeros_like(state.uav_pos) if prev is None else (state.uav_pos - prev) / sc.dt
        prev = np.array(state.uav_pos, dtype=float)
        raw = pol.raw_actions(obs)
        a = raw[..., :3]
        other = uavopt.reset(sc, draws)  # a fresh draw of every MT's task size
        redrawn = state.replace(task_bits=other.task_bits)
        a_task = pol.raw_actions(seen(redrawn, ch, vel))
        a_vel = pol.raw_actions(seen(state, ch, np.zeros_like(vel)))
        flights.append(a)
        tasks.append(np.abs(a_task[..., :3] - a).mean())
        vels.append(np.abs(a_vel[..., :3] - a).mean())
        layout, r = slice_actions(pol.layout, raw, sc.n_mt)
        d = decode_actions(sc, state, r, ch, layout)  # what the policy executes
        enc = pol.cfg.encoding
        d = set_shares(enc.allocation, sc, state, d, enc.slot_completion)
        state, _m = uavopt.step(sc, state, d, rng)
    f = np.array(flights)
    return {
        "between slots": float(np.abs(np.diff(f, axis=0)).mean()),
        "tasks redrawn": float(np.mean(tasks)),
        "velocity zeroed": float(np.mean(vels)),
        "xy metres between slots": float(
            np.linalg.norm(np.diff(f[..., :2], axis=0), axis=-1).mean() * sc.area_side / 2
        ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, help="a policy.pt / best.pt or a shipped name")
    ap.add_argument("--scenario", default="calibrated-v1")
    ap.add_argument("--seeds", default="5000-5004")
    ap.add_argument("--horizon", type=int, default=200)
    a = ap.parse_args()
    from rl.policy import load_policy

    sc = uavopt.load_scenario(a.scenario)
    pol = load_policy(a.policy)
    if not hasattr(pol, "raw_actions"):
        raise SystemExit(f"flight_jitter: {a.policy} is not a learned policy (no raw actions)")
    rows = [jitter(sc, pol, s, a.horizon) for s in parse_seeds(a.seeds)]
    print(f"{a.policy}: {a.scenario}, seeds {a.seeds}, {a.horizon} slots")
    for key in rows[0]:
        vals = np.array([r[key] for r in rows])
        print(f"  {key:>24}: {vals.mean():.4f} (seeds {vals.min():.4f}-{vals.max():.4f})")
    print("mean |Δ| of the raw flight action (x, y, z in [-1, 1]) per UAV and entry")


if __name__ == "__main__":
    main()
