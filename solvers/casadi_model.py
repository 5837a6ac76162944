"""The SPEC model as CasADi expressions, for the trajectory planners.

Every function mirrors a numpy function of :mod:`uavopt` (named in its docstring)
and takes CasADi matrices (``SX``, ``MX`` or ``DM``) where the numpy one takes
arrays: positions ``uav_pos (N, 3)``, ``mt_pos (M, 3)`` [m], per-pair quantities as
``(N, M)`` matrices, per-task quantities as ``(M, 1)`` columns. No batch axis: the
planners map one slot's function over the horizon with ``Function.map``.
``tests/test_planner.py`` checks each against the numpy model at random points.

Non-smooth parts of SPEC are kept exact so that the equality holds everywhere:
the clip of δ at 0 (``fmax``), the coverage sets inside the ``"coverage"``
interference sum (``if_else``; its derivative is 0, so IPOPT sees the interferer set
as fixed between iterations).
"""

from typing import Any

import casadi as ca
import numpy as np

from uavopt import Scenario
from uavopt import cost as C
from uavopt.channel import SPEED_OF_LIGHT, eta_linear, noise_power

__all__ = [
    "a2a_sinr",
    "a2g_channel",
    "planner_slot_cost",
    "propulsion_power",
    "similarity",
    "slot_terms",
]


def _pair_d2(a: Any, b: Any) -> Any:
    """Squared distances ``(A, B)`` between the rows of ``a (A, K)`` and ``b (B, K)``."""
    na, nb = a.shape[0], b.shape[0]
    total = 0
    for k in range(a.shape[1]):
        diff = ca.repmat(a[:, k], 1, nb) - ca.repmat(ca.transpose(b[:, k]), na, 1)
        total = total + diff * diff
    return total


def a2g_channel(sc: Scenario, uav_pos: Any, mt_pos: Any, horiz_eps: float = 0.0) -> dict[str, Any]:
    """Distances, LoS probability, gain and uplink SINR, ``(N, M)`` each
    (:func:`uavopt.channel.channel_state`, SPEC §3-4).

    The elevation is written atan(Δz / ρ) with ρ the horizontal distance, equal to
    SPEC's arcsin(z / d). Right below a UAV (ρ = 0) the elevation has a cusp (it
    falls linearly in ρ), whose curvature stalls IPOPT; with ``horiz_eps`` > 0 [m]
    the planners use ρ = √(ρ² + eps²), which moves θ by at most (180/π) eps / z
    degrees, only within a few eps of the point below the UAV.

    Returns a dict with ``d``, ``cover`` (1.0/0.0), ``plos``, ``gain``, ``sinr``.
    """
    n, m = uav_pos.shape[0], mt_pos.shape[0]
    rho2 = _pair_d2(uav_pos[:, :2], mt_pos[:, :2])
    dz = ca.repmat(uav_pos[:, 2], 1, m) - ca.repmat(ca.transpose(mt_pos[:, 2]), n, 1)
    d = ca.sqrt(rho2 + dz * dz)
    elev = ca.atan2(dz, ca.sqrt(rho2 + horiz_eps**2)) * (180.0 / np.pi)
    plos = 1.0 / (1.0 + sc.los_a * ca.exp(-sc.los_b * (elev - sc.los_a)))
    eta_los, eta_nlos = eta_linear(sc)
    d_fs = d if sc.z_min >= sc.d_ref else ca.fmax(d, sc.d_ref)  # d ≥ z_min: no floor needed
    fs = (4.0 * np.pi * sc.carrier_freq * d_fs / SPEED_OF_LIGHT) ** sc.path_loss_exp
    gain = 1.0 / (fs * (eta_nlos + plos * (eta_los - eta_nlos)))
    cover = ca.if_else(d <= sc.r_u2m, 1.0, 0.0)
    signal = gain * sc.p_mt
    noise = noise_power(sc, "a2g")
    if sc.interference == "orthogonal":
        sinr = signal / noise
    else:  # Σ_{k∈M_n, k≠m} h_{n,k} p_k
        covered = signal * cover
        others = ca.DM(np.ones((m, m)) - np.eye(m))
        sinr = signal / (ca.mtimes(covered, others) + noise)
    del n
    return {"d": d, "cover": cover, "plos": plos, "gain": gain, "sinr": sinr}


def a2a_sinr(sc: Scenario, uav_pos: Any) -> dict[str, Any]:
    """UAV-UAV distances, links (1.0/0.0) and A2A SINR ``(N, N)`` (0 diagonal)
    (:func:`uavopt.channel.a2a_sinr`). The planners keep UAVs d_min apart; the
    model's floor d_ref of the free-space loss is written only where d_min < d_ref
    (elsewhere it never binds on the planners' feasible set)."""
    n = uav_pos.shape[0]
    off = ca.DM(np.ones((n, n)) - np.eye(n))
    d2 = _pair_d2(uav_pos, uav_pos) + ca.DM(np.eye(n))  # unit diagonal, masked below
    d = ca.sqrt(d2)
    d_fs = d if sc.d_min >= sc.d_ref else ca.fmax(d, sc.d_ref)
    fs = (4.0 * np.pi * sc.carrier_freq * d_fs / SPEED_OF_LIGHT) ** sc.path_loss_exp
    gain = off / fs
    links = ca.if_else(d <= sc.r_u2u, 1.0, 0.0) * off
    signal = gain * sc.p_uav
    noise = noise_power(sc, "a2a")
    if sc.interference == "orthogonal":
        sinr = signal / noise
    else:  # I_{n,n'} = Σ_{k∈N_n, k∉{n,n'}} h_{k,n'} p_k
        sinr = signal / (ca.mtimes(links, signal) + noise)
    return {"d": d * off, "links": links, "sinr": sinr}


def similarity(sc: Scenario, sinr: Any) -> Any:
    """ABG similarity δ(r), elementwise (:func:`uavopt.abg_similarity`, SPEC §5)."""
    delta = sc.abg_g1 - sc.abg_g2 / (1.0 + (sc.abg_g3 * sinr) ** sc.abg_g4)
    if sc.similarity_clip:
        delta = ca.fmin(ca.fmax(delta, 0.0), sc.abg_g1)
    return delta


def propulsion_power(sc: Scenario, v2: Any, eps: float = 0.0) -> Any:
    """P(v) [W] as a function of the *squared* speed v² (:func:`uavopt.cost.propulsion_power`).

    Written in v² so that it is smooth at hover except for the parasite term
    v³ = v² √v², whose second derivative in v² is infinite at 0: with ``eps`` > 0
    [m/s] it is written v² √(v² + eps²), which is C² everywhere and differs from v³
    by at most eps² v / 2 (the planners use eps = 1e-3 m/s: < 1e-6 W).
    """
    blade = sc.p0 * (1.0 + 3.0 * v2 / sc.u_tip**2)
    q = v2 / (2.0 * sc.v0**2)
    induced = sc.p1 * ca.sqrt(1.0 / (ca.sqrt(1.0 + q * q) + q))
    cube = v2**1.5 if eps == 0.0 else v2 * ca.sqrt(v2 + eps * eps)
    parasite = 0.5 * sc.d0 * sc.air_density * sc.rotor_solidity * sc.rotor_area * cube
    return blade + induced + parasite


def _task_constants(sc: Scenario, u: Any) -> dict[str, Any]:
    """Per-task constants ``(M, 1)`` of SPEC §7-8 for task sizes ``u`` [bit]."""
    bits = sc.rho_sem * u
    cycles = bits * sc.c_dec + sc.recon_ratio * u * sc.c_com
    return {
        "bits": bits,
        "cycles": cycles,
        "lat_loc": u * (sc.c_com / sc.f_mt),
        "lat_enc": u * (sc.c_enc / sc.f_mt),
        "e_loc": sc.kappa * sc.f_mt**2 * sc.c_com * u,
        "e_enc": sc.kappa * sc.f_mt**2 * sc.c_enc * u,
    }


def _cost(sc: Scenario, latency_total: Any, energy_total: Any, sim: Any) -> Any:
    """C(t) (:func:`uavopt.cost.slot_cost`, SPEC §9)."""
    a, b, c = C.cost_weights(sc)
    return a * latency_total + b * energy_total - c * sim


def slot_terms(
    sc: Scenario,
    uav_pos: Any,
    mt_pos: Any,
    u: Any,
    serve: Any,
    execute: Any,
    bw: Any,
    bw_mig: Any,
    cpu: Any,
    speed2: Any,
) -> dict[str, Any]:
    """Latency, energy, similarity and cost of one slot (:func:`uavopt.evaluate_slot`).

    Args:
        uav_pos, mt_pos: ``(N, 3)``, ``(M, 3)`` [m].
        u: ``(M, 1)`` task sizes [bit].
        serve: ``(N, M)`` offloading I_{n,m} (one-hot columns, or 0 for local; any
            value in [0, 1] for a relaxation).
        execute: ``(N, M)`` executing UAV of each offloaded task (= ``serve`` without
            migration).
        bw, bw_mig, cpu: ``(M, 1)`` [Hz, Hz, cycles/s] as in :class:`uavopt.Decision`
            (entries of unused shares must be positive; they are multiplied by 0).
        speed2: ``(N, 1)`` squared speeds [m²/s²] of the slot's flight.

    Returns:
        dict with ``latency (M, 1)``, ``latency_total``, ``energy_total``,
        ``similarity``, ``cost``.
    """
    n, m = uav_pos.shape[0], mt_pos.shape[0]
    ch = a2g_channel(sc, uav_pos, mt_pos)
    k = _task_constants(sc, u)
    ones_n = ca.DM.ones(1, n)
    off = ca.transpose(ca.mtimes(ones_n, serve))  # (M, 1): Σ_n I
    # log2(1 + r) of the link each task uses (one-hot weighted sum)
    up_log = ca.transpose(ca.mtimes(ones_n, serve * ca.log(1.0 + ch["sinr"]) / np.log(2.0)))
    lat_off = k["lat_enc"] + k["bits"] / (bw * up_log + (1.0 - off)) + k["cycles"] / cpu
    a2a = a2a_sinr(sc, uav_pos)
    mig_log = 0
    migrated = 0
    for s in range(n):  # served by s, executed at e != s
        for e in range(n):
            if s == e:
                continue
            pair = serve[s, :] * execute[e, :]  # (1, M)
            migrated = migrated + pair
            mig_log = mig_log + pair * ca.log(1.0 + a2a["sinr"][s, e]) / np.log(2.0)
    migrated = ca.transpose(migrated)
    mig_log = ca.transpose(mig_log)
    lat_mig = migrated * k["bits"] / (bw_mig * mig_log + (1.0 - migrated))
    latency = (1.0 - off) * k["lat_loc"] + off * lat_off + lat_mig
    task_sim = ca.transpose(ca.mtimes(ones_n, serve * similarity(sc, ch["sinr"])))
    sim = ca.sum1(task_sim) / m
    mt_energy = (1.0 - off) * k["e_loc"] + off * k["e_enc"]
    comp = ca.sum1(off * sc.kappa * cpu * cpu * k["cycles"])
    fly = sc.dt * ca.sum1(propulsion_power(sc, speed2))
    latency_total = ca.sum1(latency)
    energy_total = ca.sum1(mt_energy) + comp + fly
    return {
        "latency": latency,
        "latency_total": latency_total,
        "energy_total": energy_total,
        "similarity": sim,
        "cost": _cost(sc, latency_total, energy_total, sim),
    }


def planner_slot_cost(
    sc: Scenario,
    uav_pos: Any,
    mt_pos: Any,
    u: Any,
    serve: Any,
    speed2: Any,
    eps: float = 1e-9,
    speed_eps: float = 0.0,
    horiz_eps: float = 0.0,
) -> dict[str, Any]:
    """C(t) of one slot without migration, with the shares set in closed form.

    For a fixed offloading the uplink share minimising Σ_m a_m I_m / x_m under
    Σ_m x_m ≤ W_n is x_m ∝ √a_m I_m, so the uplink latency of UAV n is
    (Σ_m √a_m I_m)² / W_n with a_m = b̂_m / log2(1 + r_{n,m}) (SPEC §10); on a
    relaxed I ∈ [0, 1] this is the perspective form, convex in I. The CPU shares
    are the latency-optimal ones, f_{n,m} = f_n √c_m I_m / Σ_k √c_k I_k (c_m the
    task's cycles), which neglects the (here ~10⁻³ times smaller) computing-energy
    term in the choice of the shares but counts its energy exactly. ``eps`` keeps
    the share of a UAV serving nobody finite.

    Args as :func:`slot_terms`, ``serve (N, M)`` relaxed or integer; ``speed_eps``
    and ``horiz_eps`` smooth v³ at hover and the elevation below a UAV
    (:func:`propulsion_power`, :func:`a2g_channel`; 0 = exact).

    Returns:
        dict with ``latency_total``, ``energy_total``, ``similarity``, ``cost``,
        ``uav_energy (N, 1)`` [J, flight + computing], ``cpu_share (N, M)`` (fractions
        of f_n), ``bw_share (N, M)`` (of W_n), ``cover`` and ``d (N, M)``.
    """
    n, m = uav_pos.shape[0], mt_pos.shape[0]
    ch = a2g_channel(sc, uav_pos, mt_pos, horiz_eps)
    k = _task_constants(sc, u)
    ones_n = ca.DM.ones(1, n)
    off = ca.transpose(ca.mtimes(ones_n, serve))  # (M, 1)
    bits_row = ca.repmat(ca.transpose(k["bits"]), n, 1)
    sqrt_a = ca.sqrt(bits_row / (ca.log(1.0 + ch["sinr"]) / np.log(2.0)))  # (N, M)
    up = ca.sum2(sqrt_a * serve)  # (N, 1)
    sqrt_c = ca.repmat(ca.transpose(ca.sqrt(k["cycles"])), n, 1)
    cp = ca.sum2(sqrt_c * serve)
    latency_total = (
        ca.sum1((1.0 - off) * k["lat_loc"] + off * k["lat_enc"])
        + ca.sum1(up * up) / sc.bw_uav
        + ca.sum1(cp * cp) / sc.f_uav
    )
    cpu_share = sqrt_c * serve / ca.repmat(cp + eps, 1, m)
    bw_share = sqrt_a * serve / ca.repmat(up + eps, 1, m)
    cyc_row = ca.repmat(ca.transpose(k["cycles"]), n, 1)
    comp = sc.kappa * sc.f_uav**2 * ca.sum2(serve * cyc_row * cpu_share * cpu_share)  # (N, 1)
    fly = sc.dt * propulsion_power(sc, speed2, speed_eps)  # (N, 1)
    energy_total = ca.sum1((1.0 - off) * k["e_loc"] + off * k["e_enc"]) + ca.sum1(comp + fly)
    sim = ca.sum1(ca.sum2(serve * similarity(sc, ch["sinr"]))) / m
    return {
        "latency_total": latency_total,
        "energy_total": energy_total,
        "similarity": sim,
        "cost": _cost(sc, latency_total, energy_total, sim),
        "uav_energy": comp + fly,
        "cpu_share": cpu_share,
        "bw_share": bw_share,
        "cover": ch["cover"],
        "d": ch["d"],
    }
