"""Random instances for the tests: states with edge cases, decisions valid or not."""

import numpy as np

import uavopt
from uavopt import Decision, Scenario, State


def random_state(sc: Scenario, rng: np.random.Generator, batch=()) -> State:
    """A state from ``reset`` with some MTs moved right below a UAV and some UAVs
    put on the walls of the box, and random batteries (some nearly empty)."""
    s = uavopt.reset(sc, rng, batch)
    uav = s.uav_pos.copy()
    mt = s.mt_pos.copy()
    below = rng.random(mt.shape[:-1]) < 0.2
    pick = rng.integers(0, sc.n_uav, mt.shape[:-1])
    under = np.take_along_axis(uav, pick[..., None], axis=-2)
    mt[..., :2] = np.where(below[..., None], under[..., :2], mt[..., :2])
    wall = rng.random(uav.shape) < 0.1
    lo = np.array([0.0, 0.0, sc.z_min])
    hi = np.array([sc.area_side, sc.area_side, sc.z_max])
    side = np.where(rng.random(uav.shape) < 0.5, lo, hi)
    uav = np.where(wall, side, uav)
    battery = rng.uniform(-10.0, sc.e_batt, s.battery.shape)
    return s.replace(uav_pos=uav, mt_pos=mt, battery=battery)


def random_decision(sc: Scenario, state: State, rng: np.random.Generator) -> Decision:
    """Random decisions that may break any constraint (zero shares included)."""
    batch = state.batch_shape
    n, m = sc.n_uav, sc.n_mt
    offload = rng.integers(-1, n, (*batch, m))
    migrate = np.where(rng.random((*batch, m)) < 0.3, rng.integers(0, n, (*batch, m)), -1)

    def share(pool):
        x = rng.uniform(0, 0.6, (*batch, m)) * pool
        return np.where(rng.random(x.shape) < 0.05, 0.0, x)

    return Decision(
        offload=offload,
        migrate=migrate,
        bw=share(sc.bw_uav),
        bw_mig=share(sc.bw_a2a),
        cpu=share(sc.f_uav),
        speed=rng.uniform(0, 1.1 * sc.v_max, (*batch, n)),
        heading=rng.uniform(-np.pi - 0.1, np.pi + 0.1, (*batch, n)),
        pitch=rng.uniform(-np.pi / 2 - 0.1, np.pi / 2 + 0.1, (*batch, n)),
    )
