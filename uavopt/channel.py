"""Coverage, channel gains, noise and SINR (SPEC sections 3-4), vectorised.

All functions take any leading batch shape ``...``; ``N`` UAVs, ``M`` MTs; numpy
arrays or torch tensors (:mod:`uavopt.backend`), float64. SINR depends on positions
only, never on offloading or allocation (SPEC §4).
"""

import math
from typing import NamedTuple

import numpy as np

from . import backend as bk
from .backend import namespace
from .scenario import Scenario

__all__ = [
    "SPEED_OF_LIGHT",
    "Channel",
    "a2a_gain",
    "a2a_sinr",
    "a2g_gain",
    "a2g_sinr",
    "channel_state",
    "coverage",
    "db_to_linear",
    "dbm_to_watt",
    "elevation_deg",
    "eta_linear",
    "free_space_loss",
    "los_probability",
    "mt_distances",
    "noise_power",
    "served_links",
    "uav_distances",
    "uav_links",
]

#: Speed of light [m/s], fixed by SPEC §11 so that independent codes agree to 1e-9.
SPEED_OF_LIGHT = 3e8


def dbm_to_watt(x_dbm: np.ndarray | float) -> np.ndarray | float:
    """x dBm -> W: 10^((x - 30)/10) (SPEC §11)."""
    return 10.0 ** ((bk.asfloat(x_dbm) - 30.0) / 10.0)


def db_to_linear(x_db: np.ndarray | float) -> np.ndarray | float:
    """x dB -> linear ratio 10^(x/10) (SPEC §11)."""
    return 10.0 ** (bk.asfloat(x_db) / 10.0)


def _pair_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """‖a - b‖ over the last axis (length 3), broadcasting the others.

    Summed coordinate by coordinate, ((a0-b0)² + (a1-b1)²) + (a2-b2)², the same
    operations in the same order on every path below, so that every path gives the
    same bits. ``a`` and ``b`` of one shape (numpy) take the difference in one
    contiguous pass first: much faster than three strided slices.
    """
    if not bk.is_torch(a) and a.shape == b.shape:
        d = a - b
        d *= d
        total = d[..., 0] + d[..., 1]
        total += d[..., 2]
        return np.sqrt(total, out=total)
    total = None
    for k in range(3):
        d = a[..., k] - b[..., k]
        total = d * d if total is None else total + d * d
    return namespace(total).sqrt(total)


#: Batch rows from which the numpy pair distances between two point sets run with
#: the batch as the innermost (longest) axis; below, the broadcast form is faster.
BATCH_LAST_MIN_ROWS = 64


def _cross_distance(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """‖p_i - q_j‖ for ``p (..., P, 3)``, ``q (..., Q, 3)`` -> ``(..., P, Q)``.

    numpy with many batch rows: the broadcast over two short axes makes numpy's inner
    loops 3 long, so the points are moved to a batch-last layout ``(P, 3, rows)``
    first (inner loops as long as the batch), computed as a
    ``(P, Q, rows)`` array, copied back to C order; the numbers are those of
    :func:`_pair_distance`.
    """
    batch = tuple(p.shape[:-2])
    rows = math.prod(batch)
    if bk.is_torch(p) or rows < BATCH_LAST_MIN_ROWS or tuple(q.shape[:-2]) != batch:
        return _pair_distance(p[..., :, None, :], q[..., None, :, :])
    pt = np.ascontiguousarray(p.reshape(rows, *p.shape[-2:]).transpose(1, 2, 0))
    qt = pt if q is p else np.ascontiguousarray(q.reshape(rows, *q.shape[-2:]).transpose(1, 2, 0))
    d = pt[:, None] - qt[None, :]  # (P, Q, 3, rows)
    d *= d
    total = d[:, :, 0] + d[:, :, 1]
    total += d[:, :, 2]
    np.sqrt(total, out=total)
    out = np.ascontiguousarray(total.transpose(2, 0, 1))  # C order for what follows
    return out.reshape(*batch, p.shape[-2], q.shape[-2])


def mt_distances(uav_pos: np.ndarray, mt_pos: np.ndarray) -> np.ndarray:
    """UAV-MT distances d_{n,m}: ``(..., N, 3), (..., M, 3) -> (..., N, M)`` [m]."""
    return _cross_distance(uav_pos, mt_pos)


def uav_distances(uav_pos: np.ndarray) -> np.ndarray:
    """UAV-UAV distances d_{n,n'}: ``(..., N, 3) -> (..., N, N)`` [m]."""
    return _cross_distance(uav_pos, uav_pos)


def coverage(sc: Scenario, d_mt: np.ndarray) -> np.ndarray:
    """``(..., N, M)`` bool: m ∈ M_n, i.e. d_{n,m} ≤ R_U2M (SPEC §3)."""
    return d_mt <= sc.r_u2m


def uav_links(sc: Scenario, d_uav: np.ndarray) -> np.ndarray:
    """``(..., N, N)`` bool: n' ∈ N_n, i.e. n' ≠ n and d_{n,n'} ≤ R_U2U (SPEC §3)."""
    n = d_uav.shape[-1]
    return (d_uav <= sc.r_u2u) & ~bk.eye(n, d_uav)


def elevation_deg(uav_z: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Elevation angle θ = (180/π) arcsin(z_n / d_{n,m}) in degrees, elementwise.

    ``uav_z`` [m] and ``d`` [m] broadcast together. An MT right below its UAV has
    d = z and θ = 90°; the ratio is capped at 1 against rounding.
    """
    ratio = bk.asfloat(uav_z, d) / d
    xp = namespace(ratio)
    return xp.arcsin(xp.clip(ratio, -1.0, 1.0)) * (180.0 / np.pi)


def los_probability(sc: Scenario, elev_deg: np.ndarray) -> np.ndarray:
    """P_LoS = 1 / (1 + κ0 exp(-κ1 (θ - κ0))), θ in degrees (Al-Hourani 2014)."""
    return 1.0 / (1.0 + sc.los_a * namespace(elev_deg).exp(-sc.los_b * (elev_deg - sc.los_a)))


def free_space_loss(sc: Scenario, d: np.ndarray) -> np.ndarray:
    """FS = (4π f_c max(d, d_ref) / c)^λ (linear, > 0) for distances ``d`` [m].

    **[decision]** (SPEC §4) The free-space law holds in the far field only: below the
    reference distance ``sc.d_ref`` (1 m by default, far below d_min and z_min) the
    loss keeps its value at d_ref. Two UAVs at one point (a collision, counted in
    §9) then have a large but finite gain, never an infinite one; at every distance
    ≥ d_ref the value is the printed law's, bit for bit.
    """
    d = bk.clip_min(bk.asfloat(d), sc.d_ref)
    return (4.0 * np.pi * sc.carrier_freq * d / SPEED_OF_LIGHT) ** sc.path_loss_exp


def eta_linear(sc: Scenario) -> tuple[float, float]:
    """(η_LoS, η_NLoS) as linear factors (converted from dB where ``eta_unit`` is db)."""
    if sc.eta_unit == "db":
        return float(db_to_linear(sc.eta_los)), float(db_to_linear(sc.eta_nlos))
    return sc.eta_los, sc.eta_nlos


def a2g_gain(sc: Scenario, plos: np.ndarray, d_mt: np.ndarray) -> np.ndarray:
    """A2G gain h_{n,m} = 1 / (P_LoS FS η_LoS + (1 - P_LoS) FS η_NLoS), linear."""
    eta_los, eta_nlos = eta_linear(sc)
    excess = eta_nlos + plos * (eta_los - eta_nlos)
    return 1.0 / (free_space_loss(sc, d_mt) * excess)


def a2a_gain(sc: Scenario, d_uav: np.ndarray) -> np.ndarray:
    """A2A gain h_{n,n'} = 1 / FS(d_{n,n'}) (LoS only, no η); 0 on the diagonal.

    Finite everywhere: two UAVs at the same point (a collision the simulator counts)
    have the gain at ``sc.d_ref`` (:func:`free_space_loss`).
    """
    n = d_uav.shape[-1]
    h = 1.0 / free_space_loss(sc, d_uav)
    return namespace(h).where(bk.eye(n, d_uav), 0.0, h)


def noise_power(sc: Scenario, link: str) -> float:
    """Receiver noise σ² [W] of a link type, ``"a2g"`` or ``"a2a"`` (SPEC §4).

    ``noise = "power"``: the fixed power ``noise_dbm``; ``"psd"``: N0 times the
    *pool* bandwidth of the link type (W_n for A2G, W^A_n for A2A).
    """
    if link not in ("a2g", "a2a"):
        raise ValueError(f"link must be 'a2g' or 'a2a', got {link!r}")
    if sc.noise == "power":
        return float(dbm_to_watt(sc.noise_dbm))
    pool = sc.bw_uav if link == "a2g" else sc.bw_a2a
    return float(dbm_to_watt(sc.noise_dbm_per_hz)) * pool


def a2g_sinr(sc: Scenario, gain: np.ndarray, cover: np.ndarray) -> np.ndarray:
    """Uplink SINR r_{n,m} = h_{n,m} p_m / (I_{n,m} + σ²), ``(..., N, M)``.

    ``interference = "coverage"``: I_{n,m} = Σ_{k∈M_n, k≠m} h_{n,k} p_k;
    ``"orthogonal"``: I = 0.
    """
    signal = gain * sc.p_mt
    noise = noise_power(sc, "a2g")
    if sc.interference == "orthogonal":
        return signal / noise
    m = gain.shape[-1]
    covered = namespace(signal).where(cover, signal, 0.0)
    # sum over k ≠ m as a product with (1 - I): the same positive terms as a loop,
    # without the cancellation of "total minus own".
    interf = covered @ (1.0 - bk.asfloat(bk.eye(m, gain), gain))
    return signal / (interf + noise)


def a2a_sinr(sc: Scenario, gain: np.ndarray, links: np.ndarray) -> np.ndarray:
    """A2A SINR r_{n,n'} = h_{n,n'} p_n / (I_{n,n'} + σ²), ``(..., N, N)``.

    ``interference = "coverage"``: I_{n,n'} = Σ_{k∈N_n, k∉{n,n'}} h_{k,n'} p_k
    (**[decision]** the receiver n' itself is excluded); ``"orthogonal"``: I = 0.
    As printed in SPEC and the paper, the interferers are the *transmitter's*
    neighbours N_n, not the receiver's. The diagonal is 0 (no link of a UAV to
    itself). The gains are finite (:func:`a2a_gain`), so is every SINR: two UAVs at
    one point have a large one between them, and a third UAV's link to either of
    them a small one, the co-located UAV being an interferer at distance d_ref.
    """
    signal = gain * sc.p_uav
    noise = noise_power(sc, "a2a")
    if sc.interference == "orthogonal":
        return signal / noise
    # gain has a zero diagonal, so k = n' drops out; links has one, so k = n does.
    interf = bk.asfloat(links, signal) @ signal
    return signal / (interf + noise)


class Channel(NamedTuple):
    """Every position-dependent link quantity of one slot (SPEC §3-4).

    Attributes:
        d_mt: ``(..., N, M)`` [m] UAV-MT distances.
        d_uav: ``(..., N, N)`` [m] UAV-UAV distances.
        cover: ``(..., N, M)`` bool, m ∈ M_n.
        links: ``(..., N, N)`` bool, n' ∈ N_n.
        plos: ``(..., N, M)`` LoS probability.
        gain: ``(..., N, M)`` A2G gain h_{n,m} (linear).
        gain_a2a: ``(..., N, N)`` A2A gain h_{n,n'} (linear, 0 diagonal).
        sinr: ``(..., N, M)`` uplink SINR r_{n,m} (linear).
        sinr_a2a: ``(..., N, N)`` A2A SINR r_{n,n'} (linear, 0 diagonal).
    """

    d_mt: np.ndarray
    d_uav: np.ndarray
    cover: np.ndarray
    links: np.ndarray
    plos: np.ndarray
    gain: np.ndarray
    gain_a2a: np.ndarray
    sinr: np.ndarray
    sinr_a2a: np.ndarray


def channel_state(sc: Scenario, uav_pos: np.ndarray, mt_pos: np.ndarray) -> Channel:
    """All link quantities at positions ``uav_pos (..., N, 3)``, ``mt_pos (..., M, 3)``."""
    uav_pos = bk.asfloat(uav_pos)
    mt_pos = bk.asfloat(mt_pos, uav_pos)
    d_mt = mt_distances(uav_pos, mt_pos)
    d_uav = uav_distances(uav_pos)
    cover = coverage(sc, d_mt)
    links = uav_links(sc, d_uav)
    plos = los_probability(sc, elevation_deg(uav_pos[..., :, None, 2], d_mt))
    gain = a2g_gain(sc, plos, d_mt)
    gain_a2a = a2a_gain(sc, d_uav)
    sinr = a2g_sinr(sc, gain, cover)
    sinr_a2a = a2a_sinr(sc, gain_a2a, links)
    return Channel(d_mt, d_uav, cover, links, plos, gain, gain_a2a, sinr, sinr_a2a)


def _row_offsets(batch: tuple[int, ...], n: int, like: object) -> object:
    """``(*batch, 1)`` offsets b·n of each batch entry's first row, on ``like``'s backend."""
    rows = math.prod(batch)
    return bk.arange(rows, like).reshape(*batch, 1) * n


def _gather_rows(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``x (..., N, K)``, ``idx (..., M)`` -> ``x[..., idx, :]`` as ``(..., M, K)``."""
    batch, n = tuple(x.shape[:-2]), x.shape[-2]
    rows = math.prod(batch)
    flat = _row_offsets(batch, n, idx) + idx
    return bk.take_rows(x.reshape(rows * n, x.shape[-1]), flat)


def served_links(
    sc: Scenario,
    uav_pos: np.ndarray,
    mt_pos: np.ndarray,
    serv: np.ndarray,
    exe: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The link quantities each MT's task uses, ``(..., M)`` each.

    Args:
        uav_pos, mt_pos: ``(..., N, 3)``, ``(..., M, 3)`` [m].
        serv: ``(..., M)`` serving UAV of each MT (any valid index for local tasks).
        exe: ``(..., M)`` executing UAV (= ``serv`` without migration).

    Returns:
        ``covered`` (m ∈ M_serv), ``sinr`` (uplink r_{serv,m}), ``linked``
        (exe ∈ N_serv) and ``sinr_a2a`` (r_{serv,exe}; 0 where exe = serv).

    With ``interference = "orthogonal"`` a link's SINR depends on its own two ends
    only, so just the M used links are computed (the same functions as
    :func:`channel_state`, on gathered positions); with ``"coverage"`` the full
    channel is needed for the interference sums and is gathered from.
    """
    if sc.interference == "coverage":
        ch = channel_state(sc, uav_pos, mt_pos)
        s_idx = serv[..., None, :]
        n = ch.links.shape[-1]
        flat = serv * n + exe
        batch = serv.shape[:-1]
        return (
            bk.take_along(ch.cover, s_idx, axis=-2)[..., 0, :],
            bk.take_along(ch.sinr, s_idx, axis=-2)[..., 0, :],
            bk.take_along(ch.links.reshape(*batch, n * n), flat, axis=-1),
            bk.take_along(ch.sinr_a2a.reshape(*batch, n * n), flat, axis=-1),
        )
    uav_pos = bk.asfloat(uav_pos)
    src = _gather_rows(uav_pos, serv)  # (..., M, 3)
    d = _pair_distance(src, bk.asfloat(mt_pos, uav_pos))
    plos = los_probability(sc, elevation_deg(src[..., 2], d))
    sinr = a2g_gain(sc, plos, d) * (sc.p_mt / noise_power(sc, "a2g"))
    # A2A: the N² UAV pairs are fewer than the M tasks; compute them all, then gather.
    d_uav = uav_distances(uav_pos)
    links = uav_links(sc, d_uav)
    sinr_nn = a2a_gain(sc, d_uav) * (sc.p_uav / noise_power(sc, "a2a"))
    n = d_uav.shape[-1]
    batch = tuple(serv.shape[:-1])
    pair = _row_offsets(batch, n * n, serv) + (serv * n + exe)  # flat (entry, n, n')
    linked = bk.take_rows(links.reshape(-1), pair)
    return d <= sc.r_u2m, sinr, linked, bk.take_rows(sinr_nn.reshape(-1), pair)
