"""One tiny case worked out by hand (numbers from a calculator, not from uavopt).

calibrated-v1 with one UAV at (500, 500, 100) m and one MT at (600, 500, 0) m:
d = 100·√2 = 141.421356 m, elevation 45°.
  P_LoS = 1 / (1 + 9.61·exp(-0.16·(45 - 9.61)))            = 0.9676918999
  FS    = (4π · 2e9 · 141.421356 / 3e8)^2.3                  = 2.3407621506e9
  h     = 1 / (FS · (P·1 + (1 - P)·20))                      = 2.6471496711e-10
  σ²    = 10^((-174 - 30)/10) · 20e6 W                      = 7.9621434111e-14 W
  r     = h · 0.1 / σ²                                       = 332.46696705
  δ     = 0.92 - 2.08 / (1 + (7.28·r)^0.97)                  = 0.91891489135
The task (u = 4 Mbit) is offloaded with the whole pools (20 MHz, 5 GHz), hovering:
  L = 4e6·500/1e9 + 0.8e6/(20e6·log2(1 + r)) + (0.8e6·200 + 4e6·1000)/5e9
    = 2 + 0.004772472 + 0.832                                = 2.8367724724 s
  E_m = 1e-28·(1e9)²·4e6·500 = 0.2 J;  E_com = 1e-28·(5e9)²·4.16e9 = 10.4 J
  E_fly = P(0) = P0 + P1 = 79.86 + 88.63 = 168.49 J
  C = (1/3)·L/200 + (1/3)·(0.2 + 10.4 + 168.49)/5e5 - (1/3)·δ = -0.30145761633
"""

import numpy as np

import uavopt
from uavopt import Decision, State


def _case():
    sc = uavopt.load_scenario("calibrated-v1", n_uav=1, n_mt=1)
    state = State(
        uav_pos=np.array([[500.0, 500.0, 100.0]]),
        mt_pos=np.array([[600.0, 500.0, 0.0]]),
        mt_vel=np.array([2.0]),
        mt_heading=np.array([0.0]),
        mt_heading_mean=np.array([0.0]),
        task_bits=np.array([4e6]),
        battery=np.array([sc.e_batt]),
        t=np.array(0),
    )
    dec = Decision(
        offload=np.array([0]),
        migrate=np.array([-1]),
        bw=np.array([20e6]),
        bw_mig=np.array([0.0]),
        cpu=np.array([5e9]),
        speed=np.array([0.0]),
        heading=np.array([0.0]),
        pitch=np.array([0.0]),
    )
    return sc, state, dec


def test_gain_sinr_similarity_by_hand():
    sc, state, _ = _case()
    ch = uavopt.channel_state(sc, state.uav_pos, state.mt_pos)
    np.testing.assert_allclose(ch.plos[0, 0], 0.9676918999472423, rtol=1e-12)
    np.testing.assert_allclose(ch.gain[0, 0], 2.647149671134267e-10, rtol=1e-12)
    np.testing.assert_allclose(uavopt.channel.noise_power(sc, "a2g"), 7.962143411069971e-14)
    np.testing.assert_allclose(ch.sinr[0, 0], 332.46696705485954, rtol=1e-12)
    delta = uavopt.abg_similarity(sc, ch.sinr[0, 0])
    np.testing.assert_allclose(delta, 0.9189148913495339, rtol=1e-12)


def test_hover_power_is_p0_plus_p1():
    sc = uavopt.load_scenario()
    assert uavopt.cost.propulsion_power(sc, 0.0) == 79.86 + 88.63


def test_latency_energy_cost_by_hand():
    sc, state, dec = _case()
    m = uavopt.evaluate_slot(sc, state, dec)
    np.testing.assert_allclose(m.latency[0], 2.836772472353033, rtol=1e-12)
    np.testing.assert_allclose(m.mt_energy[0], 0.2, rtol=1e-12)
    np.testing.assert_allclose(m.comp_energy[0], 10.4, rtol=1e-12)
    np.testing.assert_allclose(m.fly_energy[0], 168.49, rtol=1e-12)
    np.testing.assert_allclose(m.energy_total, 0.2 + 10.4 + 168.49, rtol=1e-12)
    np.testing.assert_allclose(m.similarity, 0.9189148913495339, rtol=1e-12)
    np.testing.assert_allclose(m.cost, -0.3014576163292562, rtol=1e-12)
    assert m.penalty == 0 and m.reward == -m.cost
    assert m.feasible
