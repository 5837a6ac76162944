"""Where a policy's Σ C and return come from, side by side for two or more policies.

    python benchmarks/policy_anatomy.py --policies kmeans-high,kmeans,runs/x/best.pt \\
        [--seeds 1000-1004] [--scenario calibrated-v1] [--set KEY=VALUE] [--horizon T] \\
        [--swap flight,altitude,horizontal,offload,shares,flight+offload] \\
        [--reference kmeans-high] [--markdown] [--out anatomy.csv]

Each policy (a heuristic's name, a shipped learned policy, a policy file or a run
folder, resolved as ``uavopt evaluate`` resolves ``--policy``) runs one
:func:`uavopt.rollout.run_episode` per seed, on the same seeds. Every figure is a
per-episode quantity averaged over the seeds:

- the return Σ r and Σ C, and Σ C split by the terms of C(t) (SPEC §7-9) with the
  weights (a, b, c) of :func:`uavopt.cost.cost_weights` applied: latency a Σ L_total
  (split into local computing, encoding on the MT, uplink, decoding and computing on
  the UAV, migration), MT energy b Σ E_m, UAV flight energy b Σ E_fly, UAV computing
  energy b Σ E_com and the similarity term -c Σ δ; the terms sum to Σ C (checked);
  beside the uplink and the computing latency, those of the same offloading and
  migration at equal shares and at the best split of each pool (Σ g_i / x_i under
  Σ x_i = X is least at x_i ∝ √g_i), so that the shares' own cost shows;
- the semantic penalty ϑ4 · (slots with δ(t) < δ_th), the misses per quarter of the
  episode, and where the misses come from: the similarity the slot's positions allow
  (every covered MT offloaded to its best-SINR UAV; SINR depends on positions only,
  SPEC §4, so no share changes δ) against what the offloading made of it (δ lost to
  tasks kept local and to tasks sent over a weaker link). A miss is "placement"
  when even that best offloading stays below δ_th, else "offloading";
- the share of tasks computed locally, offloaded and migrated, of offloaded tasks on
  their best-SINR link, their mean SINR and δ;
- bandwidth and CPU used against the budgets W_n, W^A_n, f_n (per UAV and slot,
  over the UAVs that serve, migrate or execute at least one task);
- the UAVs' altitude and speed, the horizontal distance from a UAV to the MTs it
  serves and from each MT to its nearest UAV, the elevation angle of the served links,
  the least UAV-UAV distance, the share of moves that reverse the previous slot's
  (a flight that zigzags);
- for a learned policy, the share of its raw action entries at ±1 (|a| ≥ 0.99, a
  saturated tanh, where the actor's gradient vanishes), per block of the action;
- the broken constraints by kind (those that occur for some policy).

``--swap PART`` adds, for every learned policy, a column in which one part of its
decision is replaced slot by slot by ``--reference``'s decision at the same state (the
reference's own episode is not replayed: it decides at the learned policy's states):
``flight`` (speed, heading, pitch), ``altitude`` (the policy's next horizontal
position, the reference's next altitude, flown to at most v_max), ``horizontal``
(the reference's next horizontal position, the policy's next altitude),
``offload`` (offloading, migration and shares: the reference's whole allocation at
the policy's positions), ``migrate`` (the policy's offloading, the reference's
migration for the tasks both send to the same UAV and none for the others, equal
shares: with kmeans-high, no migration), ``shares`` (the policy's offloading and
migration with equal shares, kmeans-high's share rule). Parts combine with ``+``
(``flight+offload`` is the reference itself, a check of the swap). A swap column
reports how much of the policy's gap to the reference, in Σ C and in return, it
closes.

``--complete greedy`` (or ``exact``) adds, for every policy, a column with its own
flight and the slot solver's offloading, migration and shares at that flight
(:func:`rl.policy.solve_slots`, MPC's slot completion): whether a policy's flight
loses whatever decides the rest of the slot.
"""

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uavopt.channel import channel_state, uav_distances  # noqa: E402
from uavopt.clitools import (  # noqa: E402
    distinct,
    episodes_from_args,
    fail,
    output_file,
    scenario_flags,
    scenario_from_args,
)
from uavopt.cost import (  # noqa: E402
    compute_latency,
    cost_weights,
    encode_latency,
    exec_cycles,
    feature_bits,
    local_latency,
    uplink_latency,
)
from uavopt.env.actions import slice_actions  # noqa: E402
from uavopt.io import format_table, write_csv  # noqa: E402
from uavopt.mobility import clip_to_box, fly  # noqa: E402
from uavopt.policies import (  # noqa: E402
    POLICIES,
    equal_shares,
    fly_towards,
    policy_tag,
    resolve_policy,
)
from uavopt.rollout import ci95, run_episode  # noqa: E402
from uavopt.scenario import Scenario  # noqa: E402
from uavopt.semantic import abg_similarity  # noqa: E402
from uavopt.types import VIOLATION_NAMES, Decision, SlotMetrics, State  # noqa: E402

Policy = Callable[[Scenario, State], Decision]

#: the parts ``--swap`` can replace
PARTS = ("flight", "altitude", "horizontal", "offload", "migrate", "shares")


def resolve(name: str, sc: Scenario, flag: str = "--policies") -> tuple[str, Policy, bool]:
    """``(tag, policy, learned)`` of a heuristic's name, a shipped learned policy, a
    policy file or a run folder (as ``uavopt evaluate --policy``), or a one-line
    error naming ``flag``."""
    if name in POLICIES:
        return name, POLICIES[name], False
    try:
        policy = resolve_policy(name, sc)
    except (FileNotFoundError, ValueError) as exc:
        fail(f"{flag}: {exc} (or a heuristic: {', '.join(sorted(POLICIES))})")
    return policy_tag(name), policy, True


class PartSwap:
    """``policy``'s decision with the ``parts`` (of :data:`PARTS`) of ``reference``'s
    decision at the same state, slot by slot. Both are called every slot (a learned
    policy keeps the positions it saw for its velocity observation)."""

    def __init__(self, policy: Policy, reference: Policy, parts: tuple[str, ...]) -> None:
        self.policy, self.reference, self.parts = policy, reference, parts

    def reset(self) -> None:
        for p in (self.policy, self.reference):
            if callable(getattr(p, "reset", None)):
                p.reset()

    def __call__(self, sc: Scenario, state: State) -> Decision:
        d, r = self.policy(sc, state), self.reference(sc, state)
        speed, heading, pitch = d.speed, d.heading, d.pitch
        if "flight" in self.parts:
            speed, heading, pitch = r.speed, r.heading, r.pitch
        elif {"altitude", "horizontal"} & set(self.parts):
            own = clip_to_box(sc, fly(sc, state.uav_pos, d.speed, d.heading, d.pitch))
            ref = clip_to_box(sc, fly(sc, state.uav_pos, r.speed, r.heading, r.pitch))
            target = own.copy()
            if "altitude" in self.parts:
                target[..., 2] = ref[..., 2]
            if "horizontal" in self.parts:
                target[..., :2] = ref[..., :2]
            speed, heading, pitch = fly_towards(sc, state.uav_pos, target)
        offload, migrate, bw, bw_mig, cpu = d.offload, d.migrate, d.bw, d.bw_mig, d.cpu
        if "offload" in self.parts:
            offload, migrate, bw, bw_mig, cpu = r.offload, r.migrate, r.bw, r.bw_mig, r.cpu
        elif "migrate" in self.parts:  # the reference's migration where it serves alike
            migrate = np.where((offload >= 0) & (r.offload == offload), r.migrate, -1)
            bw, bw_mig, cpu = equal_shares(sc, offload, migrate)
        elif "shares" in self.parts:
            bw, bw_mig, cpu = equal_shares(sc, offload, migrate)
        return Decision(offload, migrate, bw, bw_mig, cpu, speed, heading, pitch)


class Completed:
    """A policy's flight with the slot solver's offloading, migration and shares
    (:func:`rl.policy.solve_slots` with ``completion``)."""

    def __init__(self, policy: Policy, completion: str) -> None:
        self.policy, self.completion = policy, completion

    def reset(self) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset()

    def __call__(self, sc: Scenario, state: State) -> Decision:
        from rl.policy import solve_slots

        return solve_slots(sc, state, self.policy(sc, state), self.completion)


def _ratio(num: float, den: float) -> float:
    return num / den if den > 0 else float("nan")


class RawActions:
    """Keeps the raw actions ``(N, dim)`` in [-1, 1] of a learned policy's last call
    (:meth:`rl.policy.LearnedPolicy.raw_actions`, wrapped on the instance)."""

    def __init__(self, policy: Any) -> None:
        self.layout = policy.layout
        self.last: np.ndarray | None = None
        inner = policy.raw_actions

        def raw(obs: np.ndarray) -> np.ndarray:
            self.last = inner(obs)
            return self.last

        policy.raw_actions = raw


#: raw action entries at least this far out count as saturated (tanh at ±1)
SATURATED = 0.99


class Anatomy:
    """Per-slot sums of one episode (:meth:`slot` is ``run_episode``'s ``on_slot``);
    :meth:`summary` turns them into the episode's figures. ``probe``: a learned
    policy's :class:`RawActions`, for the share of its actions at ±1."""

    def __init__(self, sc: Scenario, horizon: int, probe: RawActions | None = None) -> None:
        self.sc, self.horizon, self.probe = sc, horizon, probe
        self.s: dict[str, float] = {}
        self.miss = np.zeros(horizon, bool)
        self.least_gap = np.inf
        self.prev_move: np.ndarray | None = None

    def add(self, key: str, value: Any) -> None:
        self.s[key] = self.s.get(key, 0.0) + float(value)

    def slot(self, t: int, state: State, d: Decision, m: SlotMetrics, nxt: State) -> None:
        sc = self.sc
        a, b, c = cost_weights(sc)
        u = np.asarray(state.task_bits, float)
        off = d.offload >= 0
        mig = off & (d.migrate >= 0)
        serv = np.where(off, d.offload, 0)
        exe = np.where(mig, d.migrate, serv)
        ch = channel_state(sc, state.uav_pos, state.mt_pos)
        cols = np.arange(sc.n_mt)
        sinr = ch.sinr[serv, cols]  # (M,) the serving link's SINR (any UAV for local)

        # ---- Σ C by term -------------------------------------------------------------
        lat_parts = {
            "lat_local": np.where(off, 0.0, local_latency(sc, u)).sum(),
            "lat_encode": np.where(off, encode_latency(sc, u), 0.0).sum(),
            "lat_uplink": np.where(
                off, uplink_latency(sc, u, np.where(off, d.bw, 1.0), sinr), 0.0
            ).sum(),
            "lat_compute": np.where(
                off, compute_latency(sc, u, np.where(off, d.cpu, 1.0)), 0.0
            ).sum(),
        }
        for k, v in lat_parts.items():
            self.add(k, a * v)
        # the same pattern's uplink and CPU latency at equal shares and at the best
        # split of each pool (Σ g_i / x_i under Σ x_i = X is least at x_i ∝ √g_i)
        g_up = feature_bits(sc, u) / np.log2(1.0 + sinr)
        for key, owner, g, pool in (
            ("uplink", serv, g_up, sc.bw_uav),
            ("compute", exe, exec_cycles(sc, u), sc.f_uav),
        ):
            for n in range(sc.n_uav):
                mine = off & (owner == n)
                self.add(f"lat_{key}_equal", a * mine.sum() * g[mine].sum() / pool)
                self.add(f"lat_{key}_best", a * np.sqrt(g[mine]).sum() ** 2 / pool)
        rest = float(m.latency_total) - sum(lat_parts.values())  # the A2A hops
        self.add("lat_migrate", a * rest if mig.any() else 0.0)
        self.add("c_latency", a * float(m.latency_total))
        self.add("c_mt_energy", b * float(np.sum(m.mt_energy)))
        self.add("c_fly_energy", b * float(np.sum(m.fly_energy)))
        self.add("c_comp_energy", b * float(np.sum(m.comp_energy)))
        self.add("c_similarity", -c * float(m.similarity))
        self.add("cost", float(m.cost))
        self.add("penalty", float(m.penalty))
        self.add("return", float(m.reward))
        for k, pen in (
            ("semantic", sc.pen_semantic),
            ("collision", sc.pen_collision),
            ("boundary", sc.pen_boundary),
            ("battery", sc.pen_battery),
        ):
            self.add(f"pen_{k}", pen * float(m.violations[k]))
        for k in VIOLATION_NAMES:
            self.add(f"v_{k}", m.violations[k])

        # ---- similarity: what the positions allow, what the offloading made of it -----
        link_sim = np.where(ch.cover, abg_similarity(sc, ch.sinr), 0.0)  # (N, M)
        best = link_sim.max(axis=0)  # (M,) the MT's best covering link (0: uncovered)
        best_uav = np.argmax(np.where(ch.cover, ch.sinr, -np.inf), axis=0)
        sim = float(m.similarity)
        reachable = float(best.mean())
        self.add("sim", sim)
        self.add("sim_reachable", reachable)
        self.add("sim_lost_local", best[~off].sum() / sc.n_mt)
        self.add("sim_lost_link", (best - m.task_similarity)[off].sum() / sc.n_mt)
        missed = sim < sc.delta_th
        self.miss[t] = missed
        self.add("miss_placement", missed and reachable < sc.delta_th)
        self.add("miss_offloading", missed and reachable >= sc.delta_th)

        # ---- offloading --------------------------------------------------------------
        n_off = int(off.sum())
        self.add("tasks", sc.n_mt)
        self.add("n_local", sc.n_mt - n_off)
        self.add("n_offloaded", n_off - int(mig.sum()))
        self.add("n_migrated", int(mig.sum()))
        self.add("n_off", n_off)
        self.add("off_best", int((off & (d.offload == best_uav)).sum()))
        self.add("off_sinr_db", (10 * np.log10(np.maximum(sinr, 1e-300)))[off].sum())
        self.add("off_sim", m.task_similarity[off].sum())
        self.add("uncovered", int((~ch.cover.any(axis=0)).sum()))
        self.add("most_served", np.bincount(serv[off], minlength=sc.n_uav).max())
        self.add("most_executed", np.bincount(exe[off], minlength=sc.n_uav).max())

        # ---- shares against the budgets, per UAV with at least one task --------------
        for key, owner, used, share, pool in (
            ("bw", serv, off, d.bw, sc.bw_uav),
            ("bw_mig", serv, mig, d.bw_mig, sc.bw_a2a),
            ("cpu", exe, off, d.cpu, sc.f_uav),
        ):
            for n in range(sc.n_uav):
                mine = used & (owner == n)
                if mine.any():
                    self.add(f"{key}_used", float(np.sum(share[mine])) / pool)
                    self.add(f"{key}_uavs", 1)

        # ---- geometry ----------------------------------------------------------------
        pos, mts = np.asarray(state.uav_pos, float), np.asarray(state.mt_pos, float)
        horiz = np.hypot(pos[:, None, 0] - mts[None, :, 0], pos[:, None, 1] - mts[None, :, 1])
        self.add("alt", pos[:, 2].mean())
        self.add("speed", np.mean(d.speed))
        self.add("dist_served", horiz[serv, cols][off].sum())
        elev = np.degrees(np.arctan2(pos[serv, 2], horiz[serv, cols]))
        self.add("elev_served", elev[off].sum())
        self.add("dist_nearest", horiz.min(axis=0).mean())
        move = fly(sc, pos, d.speed, d.heading, d.pitch) - pos  # (N, 3) commanded
        if self.prev_move is not None:
            both = (np.asarray(d.speed) > 1.0) & (np.linalg.norm(self.prev_move, axis=-1) > 1.0)
            self.add("moving_pairs", both.sum())
            self.add("reversals", (both & ((move * self.prev_move).sum(-1) < 0)).sum())
        self.prev_move = move
        if self.probe is not None and self.probe.last is not None:
            layout, raw = slice_actions(self.probe.layout, self.probe.last, sc.n_mt)
            sat = np.abs(raw) >= SATURATED
            sl = layout.slices
            self.add("sat_xy", sat[:, sl["flight"]][:, :2].mean())
            self.add("sat_z", sat[:, sl["flight"]][:, 2].mean())
            for k in ("offload", "migrate", "bw", "cpu"):
                self.add(f"sat_{k}", sat[:, sl[k]].mean())
            self.add("probed", 1)
        gaps = uav_distances(pos)[~np.eye(sc.n_uav, dtype=bool)]
        self.add("gap_min", gaps.min())
        self.least_gap = min(self.least_gap, float(gaps.min()))

    def summary(self) -> dict[str, float]:
        """The episode's figures (sums over its slots, or means where named so)."""
        s, t = self.s, self.horizon
        out = {k: s[k] for k in ("return", "cost", "penalty")}
        out.update(
            {
                k: s[k]
                for k in (
                    "c_latency",
                    "lat_local",
                    "lat_encode",
                    "lat_uplink",
                    "lat_uplink_equal",
                    "lat_uplink_best",
                    "lat_compute",
                    "lat_compute_equal",
                    "lat_compute_best",
                    "lat_migrate",
                    "c_mt_energy",
                    "c_fly_energy",
                    "c_comp_energy",
                    "c_similarity",
                )
            }
        )
        out["sim"] = s["sim"] / t
        out["sim_reachable"] = s["sim_reachable"] / t
        out["sim_lost_local"] = s["sim_lost_local"] / t
        out["sim_lost_link"] = s["sim_lost_link"] / t
        out["pen_semantic"] = s["pen_semantic"]
        out["misses"] = float(self.miss.sum())
        for chunk in np.array_split(np.arange(t), min(4, t)):
            out[f"misses_{chunk[0]}_{chunk[-1]}"] = float(self.miss[chunk].sum())
        out["miss_placement"] = s["miss_placement"]
        out["miss_offloading"] = s["miss_offloading"]
        out["local_pct"] = 100 * s["n_local"] / s["tasks"]
        out["offloaded_pct"] = 100 * s["n_offloaded"] / s["tasks"]
        out["migrated_pct"] = 100 * s["n_migrated"] / s["tasks"]
        out["off_best_pct"] = 100 * _ratio(s["off_best"], s["n_off"])
        out["off_sinr_db"] = _ratio(s["off_sinr_db"], s["n_off"])
        out["off_sim"] = _ratio(s["off_sim"], s["n_off"])
        out["uncovered_pct"] = 100 * s["uncovered"] / s["tasks"]
        out["most_served"] = s["most_served"] / t
        out["most_executed"] = s["most_executed"] / t
        for key in ("bw", "bw_mig", "cpu"):
            out[f"{key}_pct"] = 100 * _ratio(s.get(f"{key}_used", 0.0), s.get(f"{key}_uavs", 0.0))
            out[f"{key}_uavs"] = s.get(f"{key}_uavs", 0.0) / t
        out["alt"] = s["alt"] / t
        out["speed"] = s["speed"] / t
        out["dist_served"] = _ratio(s["dist_served"], s["n_off"])
        out["elev_served"] = _ratio(s["elev_served"], s["n_off"])
        out["dist_nearest"] = s["dist_nearest"] / t
        out["gap_min"] = s["gap_min"] / t
        out["gap_least"] = self.least_gap
        out["reversals_pct"] = 100 * _ratio(s.get("reversals", 0.0), s.get("moving_pairs", 0.0))
        for k in ("xy", "z", "offload", "migrate", "bw", "cpu"):
            out[f"sat_{k}"] = 100 * _ratio(s.get(f"sat_{k}", 0.0), s.get("probed", 0.0))
        for k in ("collision", "boundary", "battery"):
            out[f"pen_{k}"] = s[f"pen_{k}"]
        for k in VIOLATION_NAMES:
            out[f"v_{k}"] = s[f"v_{k}"]
        return out


def labels(sc: Scenario, horizon: int) -> dict[str, str]:
    """Row key -> the label printed for it (units in brackets)."""
    a, b, c = cost_weights(sc)
    out = {
        "return": "return Σ r",
        "cost": "Σ C",
        "penalty": "Σ penalty",
        "c_latency": f"  latency a·Σ L_total (a = {a:.3g} /s)",
        "lat_local": "    local computing",
        "lat_encode": "    encoding on the MT",
        "lat_uplink": "    uplink",
        "lat_uplink_equal": "      the same pattern at equal shares",
        "lat_uplink_best": "      the same pattern at the best split",
        "lat_compute": "    decoding + computing on the UAV",
        "lat_compute_equal": "      the same pattern at equal shares",
        "lat_compute_best": "      the same pattern at the best split",
        "lat_migrate": "    migration (A2A)",
        "c_mt_energy": f"  MT energy b·Σ E_m (b = {b:.3g} /J)",
        "c_fly_energy": "  UAV flight energy b·Σ E_fly",
        "c_comp_energy": "  UAV computing energy b·Σ E_com",
        "c_similarity": f"  similarity -c·Σ δ (c = {c:.3g})",
        "sim": "mean δ(t)",
        "sim_reachable": "  δ the positions allow (best-SINR offloading)",
        "sim_lost_local": "  δ lost to tasks kept local",
        "sim_lost_link": "  δ lost to weaker links",
        "pen_semantic": f"semantic penalty ϑ4·misses (ϑ4 = {sc.pen_semantic:g})",
        "misses": f"δ_th misses [slots] (δ_th = {sc.delta_th:g})",
    }
    for chunk in np.array_split(np.arange(horizon), min(4, horizon)):
        out[f"misses_{chunk[0]}_{chunk[-1]}"] = f"  in slots {chunk[0]}-{chunk[-1]}"
    out.update(
        {
            "miss_placement": "  positions fall short even offloading all to best",
            "miss_offloading": "  positions allow δ_th, the offloading misses it",
            "local_pct": "tasks computed locally [%]",
            "offloaded_pct": "tasks offloaded, not migrated [%]",
            "migrated_pct": "tasks migrated [%]",
            "off_best_pct": "offloaded tasks on their best-SINR UAV [%]",
            "off_sinr_db": "uplink SINR of an offloaded task [dB]",
            "off_sim": "δ of an offloaded task",
            "uncovered_pct": "MTs no UAV covers [%]",
            "most_served": "tasks at the UAV serving most (mean over slots)",
            "most_executed": "tasks at the UAV executing most (mean over slots)",
            "bw_pct": "uplink bandwidth used / W_n [%] (serving UAVs)",
            "bw_uavs": "  serving UAVs per slot",
            "bw_mig_pct": "A2A bandwidth used / W^A_n [%] (migrating UAVs)",
            "bw_mig_uavs": "  migrating UAVs per slot",
            "cpu_pct": "CPU used / f_n [%] (executing UAVs)",
            "cpu_uavs": "  executing UAVs per slot",
            "alt": "UAV altitude [m]",
            "speed": "UAV speed [m/s]",
            "dist_served": "horizontal distance UAV - served MT [m]",
            "elev_served": "elevation angle of a served MT's link [deg]",
            "dist_nearest": "horizontal distance MT - nearest UAV [m]",
            "gap_min": "least UAV-UAV distance, mean over slots [m]",
            "gap_least": "least UAV-UAV distance in the episode [m]",
            "reversals_pct": "moves reversing the previous slot's (> 90°) [%]",
            "sat_xy": f"learned flight x, y actions at ±1 (|a| ≥ {SATURATED:g}) [%]",
            "sat_z": "learned flight z actions at ±1 [%]",
            "sat_offload": "learned offloading scores at ±1 [%]",
            "sat_migrate": "learned migration logits at ±1 [%]",
            "sat_bw": "learned uplink-share logits at ±1 [%]",
            "sat_cpu": "learned CPU-share logits at ±1 [%]",
            "pen_collision": "collision penalty",
            "pen_boundary": "boundary penalty",
            "pen_battery": "battery penalty",
        }
    )
    out.update({f"v_{k}": f"violations: {k}" for k in VIOLATION_NAMES})
    return out


def parse_swaps(text: str | None) -> list[tuple[str, ...]]:
    """``--swap`` as a list of part tuples, or a one-line error."""
    if not text:
        return []
    items = [s.strip() for s in text.split(",")]
    distinct(items, "--swap")
    out = []
    for item in items:
        parts = tuple(p.strip() for p in item.split("+"))
        bad = [p for p in parts if p not in PARTS]
        if bad or len(set(parts)) != len(parts):
            fail(f"--swap: {item!r}: parts are {', '.join(PARTS)}, joined by + (each once)")
        if "flight" in parts and {"altitude", "horizontal"} & set(parts):
            fail(f"--swap: {item!r}: flight already holds altitude and horizontal")
        if "offload" in parts and {"migrate", "shares"} & set(parts):
            fail(f"--swap: {item!r}: offload already holds the reference's migration and shares")
        if "migrate" in parts and "shares" in parts:
            fail(f"--swap: {item!r}: migrate already sets equal shares")
        out.append(parts)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--policies",
        required=True,
        help="two or more, comma separated: heuristics, shipped names, .pt files or run folders",
    )
    p.add_argument("--seeds", default="1000-1004", help="N, A-B or a comma list")
    p.add_argument("--horizon", type=int, help="slots per episode (default the scenario's T)")
    scenario_flags(p)
    p.add_argument(
        "--swap",
        help=f"parts ({', '.join(PARTS)}, joined by +) of every "
        "learned policy's decision to replace by --reference's",
    )
    p.add_argument("--reference", default="kmeans-high", help="the swap's source policy")
    p.add_argument(
        "--complete",
        choices=("greedy", "exact"),
        help="also every policy's flight completed by the slot solver (that method)",
    )
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--markdown", action="store_true", help="print a markdown table")
    p.add_argument("--out", help="also write the table (and per-seed rows) to this CSV")
    args = p.parse_args()

    sc = scenario_from_args(args)
    seeds, horizon = episodes_from_args(args, sc)
    if args.threads < 1:
        fail(f"--threads must be >= 1, got {args.threads}")
    names = [s.strip() for s in args.policies.split(",")]
    distinct(names, "--policies")
    if len(names) < 2:
        fail(f"--policies needs two or more policies to compare, got {args.policies!r}")
    swaps = parse_swaps(args.swap)
    out_csv = None if args.out is None else output_file(args.out, "--out")
    if any(n not in POLICIES for n in [*names, args.reference]):
        import torch

        torch.set_num_threads(args.threads)

    # (tag, policy, the learned policy's action probe or None)
    columns: list[tuple[str, Policy, RawActions | None]] = []
    learned: list[tuple[str, Policy, RawActions]] = []
    ref_tag = None
    for name in names:
        tag, policy, is_learned = resolve(name, sc)
        while tag in [c[0] for c in columns]:
            tag += "'"
        probe = RawActions(policy) if is_learned else None
        columns.append((tag, policy, probe))
        if probe is not None:
            learned.append((tag, policy, probe))
        if name == args.reference:
            ref_tag = tag
    reference = None
    swap_base: dict[str, str] = {}  # swap column -> the learned policy's column
    if swaps:
        if not learned:
            fail("--swap replaces parts of a learned policy's decision; --policies has none")
        reference = resolve(args.reference, sc, "--reference")[1]
        for tag, policy, probe in learned:
            for parts in swaps:
                swapped = PartSwap(policy, reference, parts)
                columns.append((f"{tag}[{'+'.join(parts)}]", swapped, probe))
                swap_base[columns[-1][0]] = tag

    if args.complete:
        for tag, policy, _probe in list(columns):
            columns.append((f"{tag}[completed]", Completed(policy, args.complete), None))

    per_seed: dict[str, list[dict[str, float]]] = {}
    for tag, policy, probe in columns:
        rows = []
        for seed in seeds:
            anat = Anatomy(sc, horizon, probe)
            ep = run_episode(sc, policy, seed, horizon, on_slot=anat.slot)
            row = anat.summary()
            for k in ("cost", "return", "penalty"):  # the sums agree with the model's own
                if not np.isclose(row[k], ep.summary[k], rtol=1e-9, atol=1e-9):
                    raise AssertionError(f"{tag} seed {seed}: {k} {row[k]} != {ep.summary[k]}")
            terms = ("c_latency", "c_mt_energy", "c_fly_energy", "c_comp_energy", "c_similarity")
            if not np.isclose(sum(row[k] for k in terms), row["cost"], rtol=1e-9, atol=1e-9):
                raise AssertionError(f"{tag} seed {seed}: the terms do not sum to Σ C")
            rows.append(row)
        per_seed[tag] = rows
        print(
            f"{tag}: {len(seeds)} episode(s) of {horizon} slots, Σ C "
            f"{np.mean([r['cost'] for r in rows]):.4f}",
            file=sys.stderr,
        )

    means = {
        tag: {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
        for tag, rows in per_seed.items()
    }
    label = labels(sc, horizon)
    keys = list(next(iter(means.values())))
    quiet = [
        k
        for k in keys
        if (
            (k.startswith(("v_", "pen_")) and k != "pen_semantic")
            and all(m[k] == 0 for m in means.values())
        )
        or all(np.isnan(m[k]) for m in means.values())
    ]
    table = []
    for k in keys:
        if k in quiet:
            continue
        table.append({"quantity": label[k], **{tag: means[tag][k] for tag in means}})

    first = columns[0][0]
    for k, name in (("cost", "Σ C"), ("return", "return")):
        row = {"quantity": f"Δ {name} vs {first}, paired (± 95 %)"}
        for tag in means:
            diff = [x[k] - y[k] for x, y in zip(per_seed[tag], per_seed[first], strict=True)]
            row[tag] = f"{np.mean(diff):+.3f} ± {ci95(diff):.3f}"
        table.append(row)
    if swaps:
        ref_rows = per_seed.get(ref_tag) if ref_tag else None
        if ref_rows is None:  # the reference is not among --policies: run it here
            ref_rows = []
            for seed in seeds:
                anat = Anatomy(sc, horizon)
                run_episode(sc, reference, seed, horizon, on_slot=anat.slot)
                ref_rows.append(anat.summary())
        ref_mean = {k: float(np.mean([r[k] for r in ref_rows])) for k in ("cost", "return")}
        for k, name in (("cost", "Σ C"), ("return", "return")):
            row = {"quantity": f"gap to {args.reference} closed, {name} [%]"}
            for tag in means:
                base = swap_base.get(tag)
                if base is None:
                    row[tag] = ""
                    continue
                gap = ref_mean[k] - means[base][k]
                row[tag] = f"{100 * (means[tag][k] - means[base][k]) / gap:.1f}" if gap else "nan"
            table.append(row)

    print(
        f"{sc.name}, seeds {args.seeds}, {horizon} slots: per-episode figures, mean over "
        f"{len(seeds)} seed(s)"
    )
    print(format_table(table, markdown=args.markdown))
    if out_csv is not None:
        flat = [{"policy": tag, "seed": "mean", **means[tag]} for tag in means]
        flat += [
            {"policy": tag, "seed": s, **r}
            for tag, rows in per_seed.items()
            for s, r in zip(seeds, rows, strict=True)
        ]
        write_csv(out_csv, flat)
        print(f"wrote {out_csv}")


if __name__ == "__main__":
    main()
