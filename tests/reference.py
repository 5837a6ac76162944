"""A slow, loop-per-entity reference of SPEC sections 2-9, written from the equations.

It shares no code with ``uavopt``'s physics: plain Python floats, ``math`` and loops
over UAVs and MTs, one unbatched slot at a time. The vectorised model is tested equal
to it on random instances (tests/test_reference.py) and timed against it
(benchmarks/model_throughput.py).
"""

import math

C_LIGHT = 3e8


def dbm_to_w(x):
    return 10 ** ((x - 30) / 10)


def dist(a, b):
    return math.sqrt(sum((a[k] - b[k]) ** 2 for k in range(3)))


def free_space(sc, d):
    """(4π f_c d / c)^λ, the distance held at d_ref below it (SPEC §4, far field)."""
    return (4 * math.pi * sc.carrier_freq * max(d, sc.d_ref) / C_LIGHT) ** sc.path_loss_exp


def a2g_gain(sc, q_uav, q_mt):
    d = dist(q_uav, q_mt)
    theta = (180 / math.pi) * math.asin(min(q_uav[2] / d, 1.0))
    plos = 1 / (1 + sc.los_a * math.exp(-sc.los_b * (theta - sc.los_a)))
    fs = free_space(sc, d)
    if sc.eta_unit == "db":
        eta_l, eta_n = 10 ** (sc.eta_los / 10), 10 ** (sc.eta_nlos / 10)
    else:
        eta_l, eta_n = sc.eta_los, sc.eta_nlos
    return 1 / (plos * fs * eta_l + (1 - plos) * fs * eta_n), plos, d


def a2a_gain(sc, qa, qb):
    return 1 / free_space(sc, dist(qa, qb))


def channel(sc, uav_pos, mt_pos):
    """Returns dicts keyed (n, m) / (n, n'): cover, links, gain, plos, sinr, sinr_a2a."""
    N, M = len(uav_pos), len(mt_pos)
    cover, gain, plos = {}, {}, {}
    for n in range(N):
        for m in range(M):
            h, p, d = a2g_gain(sc, uav_pos[n], mt_pos[m])
            gain[n, m], plos[n, m], cover[n, m] = h, p, d <= sc.r_u2m
    links, gain_a2a = {}, {}
    for n in range(N):
        for k in range(N):
            if n != k:
                links[n, k] = dist(uav_pos[n], uav_pos[k]) <= sc.r_u2u
                gain_a2a[n, k] = a2a_gain(sc, uav_pos[n], uav_pos[k])
    if sc.noise == "power":
        noise_g = noise_a = dbm_to_w(sc.noise_dbm)
    else:
        noise_g = dbm_to_w(sc.noise_dbm_per_hz) * sc.bw_uav
        noise_a = dbm_to_w(sc.noise_dbm_per_hz) * sc.bw_a2a
    sinr = {}
    for n in range(N):
        for m in range(M):
            interf = 0.0
            if sc.interference == "coverage":
                for k in range(M):
                    if k != m and cover[n, k]:
                        interf += gain[n, k] * sc.p_mt
            sinr[n, m] = gain[n, m] * sc.p_mt / (interf + noise_g)
    sinr_a2a = {}
    for n in range(N):
        for j in range(N):
            if n == j:
                continue
            interf = 0.0
            if sc.interference == "coverage":
                for k in range(N):
                    if k != n and k != j and links[n, k]:
                        interf += gain_a2a[k, j] * sc.p_uav
            sinr_a2a[n, j] = gain_a2a[n, j] * sc.p_uav / (interf + noise_a)
    return dict(cover=cover, links=links, gain=gain, plos=plos, sinr=sinr, sinr_a2a=sinr_a2a)


def similarity(sc, r):
    delta = sc.abg_g1 - sc.abg_g2 / (1 + (sc.abg_g3 * r) ** sc.abg_g4)
    if sc.similarity_clip:
        delta = min(max(delta, 0.0), sc.abg_g1)
    return delta


def propulsion(sc, v):
    return (
        sc.p0 * (1 + 3 * v**2 / sc.u_tip**2)
        + sc.p1 * (math.sqrt(1 + v**4 / (4 * sc.v0**4)) - v**2 / (2 * sc.v0**2)) ** 0.5
        + 0.5 * sc.d0 * sc.air_density * sc.rotor_solidity * sc.rotor_area * v**3
    )


def _div(a, b):
    return a / b if b > 0 else math.inf


def evaluate(sc, state, dec):
    """One unbatched slot. ``state`` and ``dec`` hold numpy arrays of one entry."""
    N, M = sc.n_uav, sc.n_mt
    uav = [list(map(float, state.uav_pos[n])) for n in range(N)]
    mt = [list(map(float, state.mt_pos[m])) for m in range(M)]
    ch = channel(sc, uav, mt)
    latency, mt_energy, task_sim = [0.0] * M, [0.0] * M, [0.0] * M
    comp = [0.0] * N
    bw_sum, bwm_sum, cpu_sum = [0.0] * N, [0.0] * N, [0.0] * N
    viol = dict.fromkeys(
        [
            "offload_coverage",
            "migrate_local",
            "migrate_link",
            "bw_positive",
            "bw_mig_positive",
            "cpu_positive",
            "bw_budget",
            "bw_mig_budget",
            "cpu_budget",
            "speed",
            "heading",
            "pitch",
            "boundary",
            "collision",
            "battery",
            "semantic",
        ],
        0,
    )
    for m in range(M):
        u = float(state.task_bits[m])
        n = int(dec.offload[m])
        j = int(dec.migrate[m])
        bhat, uhat = sc.rho_sem * u, sc.recon_ratio * u
        if n < 0:
            latency[m] = u * sc.c_com / sc.f_mt
            mt_energy[m] = sc.kappa * sc.f_mt**2 * u * sc.c_com
            if j >= 0:
                viol["migrate_local"] += 1
            continue
        bw, cpu = float(dec.bw[m]), float(dec.cpu[m])
        e = j if j >= 0 else n
        rate = bw * math.log2(1 + ch["sinr"][n, m])
        lat = u * sc.c_enc / sc.f_mt + _div(bhat, rate)
        lat += _div(bhat * sc.c_dec, cpu) + _div(uhat * sc.c_com, cpu)
        if j >= 0:
            bwm = float(dec.bw_mig[m])
            r_a = ch["sinr_a2a"][n, j] if j != n else 0.0
            lat += _div(bhat, bwm * math.log2(1 + r_a))
            bwm_sum[n] += bwm
            if not (j != n and ch["links"][n, j]):
                viol["migrate_link"] += 1
            if not bwm > 0:
                viol["bw_mig_positive"] += 1
        latency[m] = lat
        mt_energy[m] = sc.kappa * sc.f_mt**2 * u * sc.c_enc
        task_sim[m] = similarity(sc, ch["sinr"][n, m])
        comp[e] += sc.kappa * cpu**2 * (bhat * sc.c_dec + uhat * sc.c_com)
        bw_sum[n] += bw
        cpu_sum[e] += cpu
        viol["offload_coverage"] += not ch["cover"][n, m]
        viol["bw_positive"] += not bw > 0
        viol["cpu_positive"] += not cpu > 0
    tol = 1 + 1e-9
    new_pos = []
    fly = [0.0] * N
    for n in range(N):
        viol["bw_budget"] += bw_sum[n] > sc.bw_uav * tol
        viol["bw_mig_budget"] += bwm_sum[n] > sc.bw_a2a * tol
        viol["cpu_budget"] += cpu_sum[n] > sc.f_uav * tol
        v, th, ph = float(dec.speed[n]), float(dec.heading[n]), float(dec.pitch[n])
        viol["speed"] += not (0 <= v <= sc.v_max)
        viol["heading"] += not (-math.pi <= th < math.pi)
        viol["pitch"] += not (abs(ph) <= math.pi / 2)
        fly[n] = sc.dt * propulsion(sc, v)
        q = [
            uav[n][0] + v * sc.dt * math.cos(ph) * math.cos(th),
            uav[n][1] + v * sc.dt * math.cos(ph) * math.sin(th),
            uav[n][2] + v * sc.dt * math.sin(ph),
        ]
        lo = [0.0, 0.0, sc.z_min]
        hi = [sc.area_side, sc.area_side, sc.z_max]
        tol_m = 1e-6
        viol["boundary"] += any(q[k] < lo[k] - tol_m or q[k] > hi[k] + tol_m for k in range(3))
        new_pos.append([min(max(q[k], lo[k]), hi[k]) for k in range(3)])
    for n in range(N):
        for k in range(N):
            if n != k and dist(new_pos[n], new_pos[k]) < sc.d_min:
                viol["collision"] += 1
    uav_energy = [fly[n] + comp[n] for n in range(N)]
    battery_next = [float(state.battery[n]) - uav_energy[n] for n in range(N)]
    viol["battery"] = sum(b < 0 for b in battery_next)
    sim = sum(task_sim) / M
    viol["semantic"] = int(sim < sc.delta_th)
    l_tot = sum(latency)
    e_tot = sum(mt_energy) + sum(uav_energy)
    cost = (
        sc.w_latency * l_tot / (sc.horizon * sc.dt)
        + sc.w_energy * e_tot / sc.e_batt
        - sc.w_similarity * sim
    )
    penalty = (
        sc.pen_collision * viol["collision"]
        + sc.pen_boundary * viol["boundary"]
        + sc.pen_battery * viol["battery"]
        + sc.pen_semantic * viol["semantic"]
    )
    return dict(
        latency=latency,
        mt_energy=mt_energy,
        uav_energy=uav_energy,
        fly_energy=fly,
        comp_energy=comp,
        task_similarity=task_sim,
        similarity=sim,
        latency_total=l_tot,
        energy_total=e_tot,
        cost=cost,
        penalty=penalty,
        reward=-cost - penalty,
        uav_pos_next=new_pos,
        battery_next=battery_next,
        violations=viol,
    )


def move_mts(sc, state, w_v, w_h):
    """One Gauss-Markov step with given standard normals (lists of M floats)."""
    a, L = sc.gm_alpha, sc.area_side
    s = math.sqrt(1 - a * a)
    pos, vel, head, mean = [], [], [], []
    for m in range(sc.n_mt):
        v, th, tb = (
            float(state.mt_vel[m]),
            float(state.mt_heading[m]),
            float(state.mt_heading_mean[m]),
        )
        xy = [
            float(state.mt_pos[m][0]) + v * sc.dt * math.cos(th),
            float(state.mt_pos[m][1]) + v * sc.dt * math.sin(th),
        ]
        flips = []
        for k in range(2):
            x, flipped = xy[k], False
            while x < 0 or x > L:  # reflect at the walls until inside
                x = -x if x < 0 else 2 * L - x
                flipped = not flipped
            xy[k] = x
            flips.append(flipped)
        v2 = max(0.0, a * v + (1 - a) * sc.mt_speed_mean + s * sc.mt_speed_std * w_v[m])
        th2 = a * th + (1 - a) * tb + s * sc.mt_heading_std * w_h[m]
        if flips[0]:
            th2 = math.pi - th2
            tb = math.pi - tb if sc.reflect_mean_heading else tb
        if flips[1]:
            th2 = -th2
            tb = -tb if sc.reflect_mean_heading else tb
        pos.append([xy[0], xy[1], 0.0])
        vel.append(v2)
        head.append(th2)
        mean.append(tb)
    return pos, vel, head, mean
