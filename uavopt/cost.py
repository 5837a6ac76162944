"""Latency, energy and cost terms (SPEC sections 7-9), vectorised numpy.

Each term is a public function of task sizes and shares so that the solvers can
build their objectives from the same pieces; ``evaluate_slot`` assembles them.
A rate, bandwidth or CPU share of 0 (or less) gives an infinite latency, never a
negative one.
"""

import numpy as np

from . import backend as bk
from .scenario import Scenario

__all__ = [
    "compute_energy",
    "compute_latency",
    "encode_energy",
    "encode_latency",
    "exec_cycles",
    "feature_bits",
    "local_energy",
    "local_latency",
    "migration_latency",
    "propulsion_power",
    "rate",
    "recon_bits",
    "slot_cost",
    "uplink_latency",
]


def feature_bits(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """Semantic feature bits b̂ = ρ_sem · u [bit] (**[decision]** ρ_sem = 0.2)."""
    return sc.rho_sem * bk.asfloat(u)


def recon_bits(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """Reconstructed task size û = recon_ratio · u [bit] (**[decision]** û = u)."""
    return sc.recon_ratio * bk.asfloat(u)


def exec_cycles(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """Cycles a UAV spends on a received task: b̂ C_dec + û C_com [cycles]."""
    return feature_bits(sc, u) * sc.c_dec + recon_bits(sc, u) * sc.c_com


def rate(bw: np.ndarray, sinr: np.ndarray) -> np.ndarray:
    """Shannon rate W log2(1 + r) [bit/s] for bandwidth ``bw`` [Hz], linear SINR.

    No bandwidth, no rate: ``bw`` ≤ 0 gives 0, even for an SINR of inf (the model's
    are finite, SPEC §4 ``d_ref``; a caller's may not be), where the product 0 · inf
    would be NaN; the latency is then inf. ``bw`` and ``sinr`` broadcast together.
    """
    bw = bk.asfloat(bw)
    xp = bk.namespace(bw)
    with bk.errstate(invalid="ignore"):
        out = bw * xp.log2(1.0 + bk.asfloat(sinr, bw))
    starved = bw <= 0
    if starved.any():  # rare: only then pay for the where
        out = xp.where(starved, bw * 0.0, out)
    return out


def _over(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den with den ≤ 0 -> inf (a starved task never finishes).

    ``num`` and ``den`` broadcast together (e.g. ``(M, 1, 1)`` task sizes over
    ``(1, N, N)`` rates); the result has the broadcast shape, and so does the mask
    of starved entries (a rate of 0 where the bandwidth is positive: an SINR so
    low that 1 + r rounds to 1).
    """
    den = bk.asfloat(den)
    with bk.errstate(divide="ignore", invalid="ignore"):
        out = num / den
    bad = den <= 0
    if bad.any():  # rare: only then pay for the where
        out = bk.namespace(out).where(bk.asarray(bad, out), np.inf, out)
    return out


def local_latency(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """L_loc = u C_com / f_m [s]."""
    return bk.asfloat(u) * (sc.c_com / sc.f_mt)


def encode_latency(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """Semantic encoding on the MT, u C_enc / f_m [s]."""
    return bk.asfloat(u) * (sc.c_enc / sc.f_mt)


def uplink_latency(sc: Scenario, u: np.ndarray, bw: np.ndarray, sinr: np.ndarray) -> np.ndarray:
    """b̂ / R_{n,m} [s], R = W_{n,m} log2(1 + r_{n,m})."""
    return _over(feature_bits(sc, u), rate(bw, sinr))


def compute_latency(sc: Scenario, u: np.ndarray, cpu: np.ndarray) -> np.ndarray:
    """Decoding and computing at the executing UAV, (b̂ C_dec + û C_com) / f_{e,m} [s]."""
    return _over(exec_cycles(sc, u), cpu)


def migration_latency(
    sc: Scenario, u: np.ndarray, bw_mig: np.ndarray, sinr_a2a: np.ndarray
) -> np.ndarray:
    """L_mig = b̂ / R^A_{n,m} [s], R^A = W^A_{n,m} log2(1 + r_{n,e(m)})."""
    return _over(feature_bits(sc, u), rate(bw_mig, sinr_a2a))


def local_energy(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """E_loc = κ f_m² u C_com [J]."""
    return sc.kappa * sc.f_mt**2 * sc.c_com * bk.asfloat(u)


def encode_energy(sc: Scenario, u: np.ndarray) -> np.ndarray:
    """E_enc = κ f_m² u C_enc [J]."""
    return sc.kappa * sc.f_mt**2 * sc.c_enc * bk.asfloat(u)


def compute_energy(sc: Scenario, u: np.ndarray, cpu: np.ndarray) -> np.ndarray:
    """Energy of one task at its executing UAV, κ f_{e,m}² (b̂ C_dec + û C_com) [J]."""
    cpu = bk.asfloat(cpu)
    return sc.kappa * (cpu * cpu) * exec_cycles(sc, u)


def propulsion_power(sc: Scenario, v: np.ndarray) -> np.ndarray:
    """Rotary-wing propulsion power P(v) [W] at speed ``v`` [m/s] (Zeng et al. 2019).

    P(v) = P0 (1 + 3v²/U_tip²) + P1 (sqrt(1 + v⁴/(4 v0⁴)) - v²/(2 v0²))^½
    + ½ d0 ρ s A v³; P(0) = P0 + P1.
    """
    v = bk.asfloat(v)
    xp = bk.namespace(v)
    v2 = v * v
    blade = sc.p0 * (1.0 + 3.0 * v2 / sc.u_tip**2)
    q = v2 / (2.0 * sc.v0**2)
    # sqrt(1 + q²) - q, written as 1 / (sqrt(1 + q²) + q) to stay exact at high speed
    induced = sc.p1 * xp.sqrt(1.0 / (xp.sqrt(1.0 + q * q) + q))
    parasite = 0.5 * sc.d0 * sc.air_density * sc.rotor_solidity * sc.rotor_area * v2 * v
    return blade + induced + parasite


def cost_weights(sc: Scenario) -> tuple[float, float, float]:
    """``(a, b, c)`` [1/s, 1/J, -] with C(t) = a L_total + b E_total - c δ(t): a =
    ω_L / (T dt), b = ω_E / E_batt, c = ω_δ (SPEC §9). The one place the weights
    are combined; the model, the solvers' coefficient forms and the CasADi program
    read them here."""
    return (
        sc.w_latency / (sc.horizon * sc.dt),
        sc.w_energy / sc.e_batt,
        sc.w_similarity,
    )


def slot_cost(
    sc: Scenario,
    latency_total: np.ndarray,
    energy_total: np.ndarray,
    similarity: np.ndarray,
) -> np.ndarray:
    """C(t) = ω_L L_total / (T dt) + ω_E E_total / E_batt - ω_δ δ(t) (SPEC §9)."""
    a, b, c = cost_weights(sc)
    return a * bk.asfloat(latency_total) + b * bk.asfloat(energy_total) - c * bk.asfloat(similarity)
