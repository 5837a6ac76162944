"""UAV kinematics, Gauss-Markov MT mobility and initial placement (SPEC section 2)."""

import numpy as np

from . import backend as bk
from .scenario import Scenario

__all__ = [
    "box_violation",
    "clip_to_box",
    "fly",
    "initial_mts",
    "initial_uav_positions",
    "move_mts",
    "pitch_in_range",
    "reflect",
]

#: Tolerance [m] of the box check, so that a move planned to end exactly on a wall
#: (say, at z_min) is not flagged for a rounding error of the kinematics.
POSITION_TOL = 1e-6

#: Attempts of the rejection sampler for UAV positions before giving up.
MAX_PLACEMENT_ATTEMPTS = 10_000


def fly(
    sc: Scenario,
    uav_pos: np.ndarray,
    speed: np.ndarray,
    heading: np.ndarray,
    pitch: np.ndarray,
) -> np.ndarray:
    """Commanded next positions q(t+1) = q + v dt (cosθV cosθH, cosθV sinθH, sinθV).

    ``uav_pos (..., N, 3)`` [m]; ``speed, heading, pitch (..., N)`` [m/s, rad, rad].
    Returns ``(..., N, 3)`` before any clipping.
    """
    uav_pos = bk.asfloat(uav_pos)
    xp = bk.namespace(uav_pos)
    step = bk.asfloat(speed, uav_pos) * sc.dt
    pitch, heading = bk.asfloat(pitch, uav_pos), bk.asfloat(heading, uav_pos)
    horiz = step * xp.cos(pitch)
    delta = xp.stack(
        [horiz * xp.cos(heading), horiz * xp.sin(heading), step * xp.sin(pitch)], axis=-1
    )
    return uav_pos + delta


def _box(sc: Scenario, like: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = bk.asfloat([0.0, 0.0, sc.z_min], like)
    hi = bk.asfloat([sc.area_side, sc.area_side, sc.z_max], like)
    return lo, hi


def box_violation(sc: Scenario, pos: np.ndarray) -> np.ndarray:
    """``(..., N)`` bool: the position lies outside [0, L]² × [z_min, z_max]
    by more than :data:`POSITION_TOL`."""
    lo, hi = _box(sc, pos)
    out = (pos < lo - POSITION_TOL) | (pos > hi + POSITION_TOL)
    return out[..., 0] | out[..., 1] | out[..., 2]  # faster than any() over 3


def clip_to_box(sc: Scenario, pos: np.ndarray) -> np.ndarray:
    """Positions clipped back into the box (**[decision]** SPEC §2: the simulator
    clips after the move and counts the commanded move as a boundary violation)."""
    lo, hi = _box(sc, pos)
    if bk.is_torch(pos):
        return pos.clip(lo, hi)
    # numpy: one clip per coordinate with scalar bounds (a broadcast of the bounds
    # over a last axis of 3 makes numpy's inner loops 3 long)
    out = np.empty_like(pos, dtype=float)
    for k in range(3):
        np.clip(pos[..., k], lo[k], hi[k], out=out[..., k])
    return out


def pitch_in_range(sc: Scenario, uav_z: np.ndarray, speed: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Pitch θV [rad] from ``a`` in [-1, 1]: sin θV = a · hi for a ≥ 0 and a · |lo| for
    a < 0, where [lo, hi] ⊆ [-1, 1] is the range of sin θV that keeps the altitude in
    [z_min, z_max] after a move of ``speed · dt`` from ``uav_z`` (SPEC §2): a = 0 is
    level flight, ±1 the steepest climb or descent allowed. Shapes broadcast; numpy
    or torch (the learners' action decoding and NSGA-II's genes share it)."""
    xp = bk.namespace(a)
    step = speed * sc.dt
    safe = xp.where(step > 0, step, 1.0)
    down = xp.where(step > 0, xp.clip((uav_z - sc.z_min) / safe, 0.0, 1.0), 1.0)
    up = xp.where(step > 0, xp.clip((sc.z_max - uav_z) / safe, 0.0, 1.0), 1.0)
    return xp.arcsin(xp.where(a >= 0, a * up, a * down))


def reflect(x: np.ndarray, side: float) -> tuple[np.ndarray, np.ndarray]:
    """Fold coordinates into [0, side] by mirror reflection at the walls.

    Returns the folded coordinates and a bool array, true where an odd number of
    reflections happened (so the direction along that axis is reversed). A point
    outside is mirrored at the wall it crossed until it lies inside (a landing
    exactly on a wall is inside); only the entries outside are touched. In closed
    form, whatever the distance: n = ceil(x / L) - 1 reflections above the area
    (x > L) and n = ceil(-x / L) below it (x < 0), the position then x - n L or
    (n + 1) L - x (n even or odd) above, x + n L or -x - (n - 1) L below (tested
    equal to one reflection at a time).
    """
    xp = bk.namespace(x)
    out = (x < 0.0) | (x > side)
    if not out.any():
        return x, out  # the common case: nobody crosses a wall
    v = x[out]
    high = v > side
    n = xp.where(high, xp.ceil(v / side) - 1.0, xp.ceil(-v / side))
    odd = (n % 2.0) == 1.0
    above = xp.where(odd, (n + 1.0) * side - v, v - n * side)
    below = xp.where(odd, -v - (n - 1.0) * side, v + n * side)
    v = xp.clip(xp.where(high, above, below), 0.0, side)  # rounding at huge |x| only
    folded = x.clone() if bk.is_torch(x) else x.copy()
    folded[out] = v
    flip = out.clone() if bk.is_torch(out) else out.copy()
    flip[out] = odd
    return folded, flip


def move_mts(
    sc: Scenario,
    mt_pos: np.ndarray,
    mt_vel: np.ndarray,
    mt_heading: np.ndarray,
    mt_heading_mean: np.ndarray,
    rng: np.random.Generator | None,
    noise: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One Gauss-Markov step of every MT (SPEC §2).

    q(t+1) = q + v(t) dt (cos θ(t), sin θ(t), 0);
    v(t+1) = max(0, α v + (1-α) v̄ + sqrt(1-α²) σ_v w);
    θ(t+1) = α θ + (1-α) θ̄ + sqrt(1-α²) σ_θ w'.
    An MT that would leave the area is reflected back in: a reflection at an x wall
    maps θ -> π - θ, at a y wall θ -> -θ; θ̄ is mirrored alike when
    ``reflect_mean_heading`` (**[decision]**).

    Shapes ``(..., M, 3)``, ``(..., M)``; draws ``w`` then ``w'`` from ``rng``,
    each of shape ``(..., M)``, unless ``noise = (w, w')`` gives them (then ``rng``
    is not used). Returns new (pos, vel, heading, heading_mean).
    """
    a = sc.gm_alpha
    s = np.sqrt(1.0 - a * a)
    xp = bk.namespace(mt_vel)
    shape = tuple(mt_vel.shape)
    if noise is None:
        if rng is None:
            raise TypeError("move_mts needs an rng or the noise (w, w')")
        noise = rng.standard_normal(shape), rng.standard_normal(shape)
    w_v, w_h = (bk.asfloat(w, mt_vel) for w in noise)
    step = mt_vel * sc.dt
    x, flip_x = reflect(mt_pos[..., 0] + step * xp.cos(mt_heading), sc.area_side)
    y, flip_y = reflect(mt_pos[..., 1] + step * xp.sin(mt_heading), sc.area_side)
    vel = a * mt_vel + (1 - a) * sc.mt_speed_mean + s * sc.mt_speed_std * w_v
    vel = bk.clip_min(vel, 0.0)
    heading = a * mt_heading + (1 - a) * mt_heading_mean + s * sc.mt_heading_std * w_h
    mean = mt_heading_mean
    if flip_x.any() or flip_y.any():
        mean = mean.clone() if bk.is_torch(mean) else mean.copy()
        for flip, mirror in ((flip_x, lambda a: np.pi - a), (flip_y, lambda a: -a)):
            heading[flip] = mirror(heading[flip])
            if sc.reflect_mean_heading:
                mean[flip] = mirror(mean[flip])
    pos = xp.stack([x, y, xp.zeros_like(x)], axis=-1)
    return pos, vel, heading, mean


def initial_uav_positions(
    sc: Scenario, rng: np.random.Generator, batch: tuple[int, ...] = ()
) -> np.ndarray:
    """UAVs uniform in the area at a uniform altitude in [z_min, z_max], resampled
    (whole batch entries at a time) until every pairwise distance is ≥ d_min.

    Returns ``(*batch, N, 3)`` [m].
    """
    shape = (*batch, sc.n_uav)
    lo = np.array([0.0, 0.0, sc.z_min])
    span = np.array([sc.area_side, sc.area_side, sc.z_max - sc.z_min])
    pos = lo + span * rng.random((*shape, 3))
    far = ~np.eye(sc.n_uav, dtype=bool)
    for _ in range(MAX_PLACEMENT_ATTEMPTS):
        diff = pos[..., :, None, :] - pos[..., None, :, :]
        d = np.sqrt(np.sum(diff * diff, axis=-1))
        bad = np.any((d < sc.d_min) & far, axis=(-1, -2))
        if not bad.any():
            return pos
        pos[bad] = lo + span * rng.random((int(bad.sum()), sc.n_uav, 3))
    raise RuntimeError(
        f"could not place {sc.n_uav} UAVs at pairwise distance >= d_min={sc.d_min} m "
        f"in {MAX_PLACEMENT_ATTEMPTS} attempts; lower d_min or n_uav"
    )


def initial_mts(
    sc: Scenario, rng: np.random.Generator, batch: tuple[int, ...] = ()
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """MTs uniform in the area (z = 0), θ̄_m ~ U[-π, π), and speed and heading drawn
    from the Gauss-Markov stationary law: v = max(0, v̄ + σ_v w), θ = θ̄ + σ_θ w'.

    Returns (pos ``(*batch, M, 3)``, vel, heading, heading_mean ``(*batch, M)``).
    """
    shape = (*batch, sc.n_mt)
    xy = sc.area_side * rng.random((*shape, 2))
    pos = np.concatenate([xy, np.zeros((*shape, 1))], axis=-1)
    mean = rng.uniform(-np.pi, np.pi, shape)
    vel = np.maximum(0.0, sc.mt_speed_mean + sc.mt_speed_std * rng.standard_normal(shape))
    heading = mean + sc.mt_heading_std * rng.standard_normal(shape)
    return pos, vel, heading, mean
