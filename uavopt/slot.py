"""One slot of the system: ``evaluate_slot``, ``reset`` and ``step`` (SPEC §1-9).

Order of events inside slot t (SPEC §1): observe q(t), u(t) -> decide -> channels,
latency, energy and similarity at q(t) -> UAVs fly (flight energy of slot t) ->
MTs move -> new tasks for t+1.

One slot of the model (check, evaluate, reset, step) stays in one module, about
440 lines, so that it reads in the SPEC's order of events.
"""

import math
from typing import Any

import numpy as np

from . import backend as bk
from . import cost as C
from .channel import served_links, uav_distances
from .mobility import box_violation, clip_to_box, fly, initial_mts, initial_uav_positions, move_mts
from .scenario import Scenario
from .semantic import abg_similarity
from .threads import THREAD_MIN_ROWS, default_threads, run_chunks
from .types import VIOLATION_NAMES, Decision, SlotMetrics, State

__all__ = [
    "BUDGET_RTOL",
    "THREAD_MIN_ROWS",
    "DecisionError",
    "check_decision",
    "default_threads",
    "evaluate_slot",
    "reset",
    "step",
]

#: Relative slack on the budget sums (bandwidth, CPU) so that shares computed as
#: fractions of a pool are not flagged for a rounding error of an ulp or two.
BUDGET_RTOL = 1e-9


class DecisionError(ValueError):
    """A decision is malformed (shape, dtype, index, non-finite value) or, in
    :func:`check_decision`, breaks a constraint."""


# ----------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------


def _check_state(sc: Scenario, state: State, finite: bool = True) -> tuple[int, ...]:
    batch = tuple(state.uav_pos.shape[:-2])
    want = {
        "uav_pos": (*batch, sc.n_uav, 3),
        "mt_pos": (*batch, sc.n_mt, 3),
        "mt_vel": (*batch, sc.n_mt),
        "mt_heading": (*batch, sc.n_mt),
        "mt_heading_mean": (*batch, sc.n_mt),
        "task_bits": (*batch, sc.n_mt),
        "battery": (*batch, sc.n_uav),
    }
    for name, shape in want.items():
        arr = getattr(state, name)
        if tuple(arr.shape) != shape:
            raise ValueError(
                f"State.{name} has shape {tuple(arr.shape)}, expected {shape} "
                f"(batch {batch}, n_uav={sc.n_uav}, n_mt={sc.n_mt})"
            )
        if finite and not bk.all_finite(arr):
            raise ValueError(f"State.{name} holds non-finite values")
    return batch


def _check_structure(
    sc: Scenario, decision: Decision, batch: tuple[int, ...], values: bool = True
) -> None:
    """Shapes, dtypes, index ranges and finiteness (``values``; else only the
    shapes): a malformed decision raises."""
    n, m = sc.n_uav, sc.n_mt
    for name, k in [
        ("offload", m),
        ("migrate", m),
        ("bw", m),
        ("bw_mig", m),
        ("cpu", m),
        ("speed", n),
        ("heading", n),
        ("pitch", n),
    ]:
        arr = getattr(decision, name)
        if not hasattr(arr, "shape"):
            arr = np.asarray(arr)
        if tuple(arr.shape) != (*batch, k):
            raise DecisionError(
                f"Decision.{name} has shape {tuple(arr.shape)}, expected {(*batch, k)} "
                f"(batch {batch}, {'n_mt' if k == m else 'n_uav'}={k})"
            )
        if not values:
            continue
        if name in ("offload", "migrate"):
            if not bk.is_integer(arr):
                raise DecisionError(
                    f"Decision.{name} must hold integers (-1 or a UAV index), got dtype {arr.dtype}"
                )
            if arr.min() < -1 or arr.max() > n - 1:
                raise DecisionError(
                    f"Decision.{name} must lie in [-1, {n - 1}] (-1 = "
                    f"{'local' if name == 'offload' else 'no migration'}), got values "
                    f"from {arr.min()} to {arr.max()}"
                )
        elif not bk.all_finite(arr):
            raise DecisionError(f"Decision.{name} holds non-finite values")


def check_decision(sc: Scenario, state: State, decision: Decision) -> None:
    """Raise :class:`DecisionError` naming each broken constraint, else return.

    Checks the decision constraints of SPEC §2 and §6 (coverage, migration links,
    positive shares, budgets, flight ranges); the outcome counts of the slot
    (boundary, collision, battery, semantic) are judged by :func:`evaluate_slot`.
    """
    metrics = evaluate_slot(sc, state, decision)
    outcome = {"boundary", "collision", "battery", "semantic"}
    broken = {k: int(v.sum()) for k, v in metrics.violations.items() if k not in outcome}
    broken = {k: v for k, v in broken.items() if v}
    if broken:
        lines = "; ".join(f"{k}: {v} ({VIOLATION_NAMES[k]})" for k, v in broken.items())
        raise DecisionError(f"decision breaks constraints: {lines}")


# ----------------------------------------------------------------------------------
# the slot
# ----------------------------------------------------------------------------------


def _per_uav_sums(owner: np.ndarray, n: int, *values: np.ndarray) -> list[np.ndarray]:
    """Σ_m [owner_m = k] v_m for k < n, for each ``v`` of ``values``.

    ``owner (..., M)`` int (-1 belongs to nobody), each ``v (..., M)``; returns one
    ``(..., N)`` array per value. One ``bincount`` over (batch entry, owner) bins:
    a scatter-add without a loop, and far faster than a one-hot product.
    """
    batch = tuple(owner.shape[:-1])
    rows = math.prod(batch)
    first = (bk.arange(rows, owner) * (n + 1)).reshape(*batch, 1)
    bins = (first + (owner + 1)).reshape(-1)  # bin 0 of each entry: nobody
    size = rows * (n + 1)
    return [bk.bincount(bins, v.reshape(-1), size).reshape(*batch, n + 1)[..., 1:] for v in values]


def evaluate_slot(sc: Scenario, state: State, decision: Decision) -> SlotMetrics:
    """Latency, energy, similarity, cost, penalties and reward of one slot.

    Everything is computed at the positions q(t) of ``state`` (SPEC §1); the flight
    decision moves the UAVs for the flight energy, the boundary and the collision
    counts. Any leading batch shape; no loops over UAVs, MTs or batch entries.

    Args:
        sc: the scenario.
        state: the slot's state, arrays with batch shape ``(...)``.
        decision: the slot's decisions, the same batch shape.

    Returns:
        :class:`SlotMetrics`; broken constraints are counted in ``violations``,
        never clipped away. An offloaded task with a zero share takes ``inf`` s.

    Raises:
        DecisionError: a malformed decision (shape, dtype, index, NaN).
    """
    batch = _check_state(sc, state)
    _check_structure(sc, decision, batch)
    n = sc.n_uav
    like = state.uav_pos  # the backend (numpy or torch, and device) of the slot
    xp = bk.namespace(like)
    u = bk.asfloat(state.task_bits, like)
    serv = bk.asarray(decision.offload, like)
    mig = bk.asarray(decision.migrate, like)
    bw = bk.asfloat(decision.bw, like)
    bw_mig = bk.asfloat(decision.bw_mig, like)
    cpu = bk.asfloat(decision.cpu, like)

    # Masks enter as 0/1 factors rather than np.where (several times faster here);
    # every blended term is finite, so 0 * term is exactly 0.
    off = serv >= 0
    migrated = off & (mig >= 0)
    f_off, f_loc, f_mig = bk.asfloat(off), bk.asfloat(~off), bk.asfloat(migrated)
    exe = serv + migrated * (mig - serv)  # executing UAV e(m), -1 local
    covered, sinr_up, link_ok, sinr_mig = served_links(
        sc, state.uav_pos, state.mt_pos, serv * off, exe * off
    )

    # ---- latency (SPEC §7) --------------------------------------------------------
    # Unused entries are ignored: a local task computes its offload branch with
    # unit shares (finite) and that branch is weighted by 0.
    lat_loc = C.local_latency(sc, u)
    lat_off = (
        C.encode_latency(sc, u)
        + C.uplink_latency(sc, u, bw * f_off + f_loc, sinr_up)
        + C.compute_latency(sc, u, cpu * f_off + f_loc)
    )
    # a local task's unused offload branch is inf where its link's rate underflows to
    # 0 (beyond ~280 dB of path loss): kept out of the blend, not 0 · inf = NaN
    lat_off = xp.where(off, lat_off, lat_loc)
    latency = lat_loc + f_off * (lat_off - lat_loc)  # inf stays inf when offloaded
    if migrated.any():
        lat_mig = C.migration_latency(sc, u, bw_mig, sinr_mig)
        latency = latency + xp.where(migrated, lat_mig, 0.0)

    # ---- similarity (SPEC §5): a migrated task keeps its A2G hop's δ --------------
    task_sim = abg_similarity(sc, sinr_up) * f_off
    similarity = task_sim.mean(axis=-1)

    # ---- energy (SPEC §8) ---------------------------------------------------------
    e_loc = C.local_energy(sc, u)
    mt_energy = e_loc + f_off * (C.encode_energy(sc, u) - e_loc)
    task_comp = C.compute_energy(sc, u, cpu) * f_off
    bw_sum, bw_mig_sum = _per_uav_sums(serv, n, bw * f_off, bw_mig * f_mig)
    cpu_sum, comp_energy = _per_uav_sums(exe, n, cpu * f_off, task_comp)
    speed = bk.asfloat(decision.speed, like)
    fly_energy = sc.dt * C.propulsion_power(sc, speed)
    uav_energy = fly_energy + comp_energy
    latency_total = latency.sum(axis=-1)
    energy_total = mt_energy.sum(axis=-1) + uav_energy.sum(axis=-1)
    cost = C.slot_cost(sc, latency_total, energy_total, similarity)

    # ---- flight and outcome counts (SPEC §2, §9) ----------------------------------
    commanded = fly(sc, state.uav_pos, speed, decision.heading, decision.pitch)
    pos_next = clip_to_box(sc, commanded)
    d_next = uav_distances(pos_next)
    close = (d_next < sc.d_min) & ~bk.eye(n, like)
    battery_next = bk.asfloat(state.battery, like) - uav_energy

    tol = 1.0 + BUDGET_RTOL
    heading = bk.asfloat(decision.heading, like)
    pitch = bk.asfloat(decision.pitch, like)
    # Conditions per task and per UAV, stacked so that one reduction counts them all.
    per_task = {
        "offload_coverage": off & ~covered,
        "migrate_local": ~off & (mig >= 0),
        "migrate_link": migrated & ~link_ok,
        "bw_positive": off & ~(bw > 0),
        "bw_mig_positive": migrated & ~(bw_mig > 0),
        "cpu_positive": off & ~(cpu > 0),
    }
    per_uav = {
        "bw_budget": bw_sum > sc.bw_uav * tol,
        "bw_mig_budget": bw_mig_sum > sc.bw_a2a * tol,
        "cpu_budget": cpu_sum > sc.f_uav * tol,
        "speed": (speed < 0) | (speed > sc.v_max),
        "heading": (heading < -np.pi) | (heading >= np.pi),
        "pitch": xp.abs(pitch) > np.pi / 2,
        "boundary": box_violation(sc, commanded),
        "battery": battery_next < 0,
    }
    violations: dict[str, np.ndarray] = {}
    for name, cond in (*per_task.items(), *per_uav.items()):
        if cond.any():
            violations[name] = bk.as_int64(cond.sum(axis=-1))
        else:  # the common case, decided without a reduction per row: a fresh zero count
            violations[name] = bk.as_int64(cond[..., 0] & False)
    violations["collision"] = bk.as_int64(close.sum(axis=(-1, -2)))
    violations["semantic"] = bk.as_int64(similarity < sc.delta_th)
    violations = {k: violations[k] for k in VIOLATION_NAMES}
    penalty = (
        sc.pen_collision * violations["collision"]
        + sc.pen_boundary * violations["boundary"]
        + sc.pen_battery * violations["battery"]
        + sc.pen_semantic * violations["semantic"]
    )
    return SlotMetrics(
        latency=latency,
        mt_energy=mt_energy,
        uav_energy=uav_energy,
        fly_energy=fly_energy,
        comp_energy=comp_energy,
        task_similarity=task_sim,
        similarity=similarity,
        latency_total=latency_total,
        energy_total=energy_total,
        cost=cost,
        penalty=penalty,
        reward=-cost - penalty,
        uav_pos_next=pos_next,
        battery_next=battery_next,
        violations=violations,
    )


def _draw_tasks(sc: Scenario, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Task sizes u_m ~ Uniform[task_bits_min, task_bits_max] [bit]."""
    return rng.uniform(sc.task_bits_min, sc.task_bits_max, shape)


def reset(
    sc: Scenario,
    rng: np.random.Generator,
    batch: tuple[int, ...] = (),
    device: Any = None,
) -> State:
    """Initial state of an episode (SPEC §2) for a batch of independent scenarios.

    Draws, in this order: UAV positions (rejection-sampled to d_min), MT positions,
    mean headings, speeds and headings, then the first tasks. ``batch`` is the
    leading batch shape of every returned array. ``device=None`` returns numpy
    arrays; a torch device (``"cpu"``, ``"cuda"``) returns float64 tensors there,
    with the same numbers (the draws are numpy's either way).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"rng must be a numpy.random.Generator (np.random.default_rng(seed)), "
            f"got {type(rng).__name__}"
        )
    batch = tuple(int(b) for b in batch)
    uav_pos = initial_uav_positions(sc, rng, batch)
    mt_pos, mt_vel, mt_heading, mt_mean = initial_mts(sc, rng, batch)
    state = State(
        uav_pos=uav_pos,
        mt_pos=mt_pos,
        mt_vel=mt_vel,
        mt_heading=mt_heading,
        mt_heading_mean=mt_mean,
        task_bits=_draw_tasks(sc, rng, (*batch, sc.n_mt)),
        battery=np.full((*batch, sc.n_uav), sc.e_batt),
        t=np.zeros(batch, dtype=np.int64),
    )
    return state if device is None else state.to(device)


def _draw(sc: Scenario, rng: np.random.Generator, shape: tuple[int, ...]) -> tuple[Any, ...]:
    """The draws of one step, in their documented order: w, w', next tasks."""
    w_v, w_h = rng.standard_normal(shape), rng.standard_normal(shape)
    return w_v, w_h, _draw_tasks(sc, rng, shape)


def _move(sc: Scenario, state: State, draws: tuple[Any, ...]) -> tuple[Any, ...]:
    """The MTs' Gauss-Markov step on the step's draws."""
    return move_mts(
        sc, state.mt_pos, state.mt_vel, state.mt_heading, state.mt_heading_mean, None, draws[:2]
    )


def _next_state(
    sc: Scenario,
    state: State,
    metrics: SlotMetrics,
    draws: tuple[Any, ...],
    moved: tuple[Any, ...] | None = None,
) -> State:
    """The state of slot t+1 from the slot's metrics, the step's draws and the moved
    MTs (moved here unless given)."""
    mt_pos, mt_vel, mt_heading, mt_mean = _move(sc, state, draws) if moved is None else moved
    return State(
        uav_pos=metrics.uav_pos_next,
        mt_pos=mt_pos,
        mt_vel=mt_vel,
        mt_heading=mt_heading,
        mt_heading_mean=mt_mean,
        task_bits=bk.asfloat(draws[2], mt_vel),
        battery=metrics.battery_next,
        t=bk.asarray(state.t, mt_vel) + 1,
    )


def _flat(x: Any, rows: int, nb: int) -> np.ndarray:
    """``x`` with its ``nb`` leading batch axes merged into one of ``rows``."""
    x = np.asarray(x)
    return x.reshape(rows, *x.shape[nb:])


def _evaluate_chunked(
    sc: Scenario, state: State, decision: Decision, threads: int, meanwhile: Any
) -> tuple[SlotMetrics, Any]:
    """:func:`evaluate_slot` on ``threads`` contiguous chunks of the batch at once,
    put back together (entry by entry the same arithmetic). ``meanwhile()`` runs on
    the calling thread while the chunks run; returns the metrics and its result."""
    batch = tuple(state.uav_pos.shape[:-2])
    nb, rows = len(batch), math.prod(batch)
    # shapes are checked on the whole batch first, so that errors name its shape;
    # each chunk checks its values
    _check_structure(sc, decision, _check_state(sc, state, finite=False), values=False)
    flat_s = {k: _flat(v, rows, nb) for k, v in state._items()}
    flat_d = {k: _flat(v, rows, nb) for k, v in decision._items()}

    def run(sl: slice) -> SlotMetrics:
        part_s = State(**{k: v[sl] for k, v in flat_s.items()})
        part_d = Decision(**{k: v[sl] for k, v in flat_d.items()})
        return evaluate_slot(sc, part_s, part_d)

    parts, extra = run_chunks(run, rows, threads, meanwhile)

    def join(arrays: list[np.ndarray]) -> np.ndarray:
        out = np.concatenate(arrays)
        return out.reshape(*batch, *out.shape[1:])

    fields: dict[str, Any] = {}
    for k, v in parts[0]._items():
        if isinstance(v, dict):
            fields[k] = {n: join([getattr(p, k)[n] for p in parts]) for n in v}
        else:
            fields[k] = join([getattr(p, k) for p in parts])
    return SlotMetrics(**fields), extra


def step(
    sc: Scenario,
    state: State,
    decision: Decision,
    rng: np.random.Generator,
    *,
    threads: int | None = None,
) -> tuple[State, SlotMetrics]:
    """Advance one slot: evaluate at q(t), fly, move MTs, draw the next tasks.

    Returns the state of slot t+1 and the :class:`SlotMetrics` of slot t. The horizon
    is not enforced here (environments reset at ``sc.horizon``). The draws, in this
    order: the Gauss-Markov noise w then w' ``(..., M)`` each, then the next tasks.

    Args:
        threads: numpy batches only: evaluate the batch in this many contiguous
            chunks on as many threads (numpy releases the GIL inside its loops).
            ``None``: :func:`default_threads` (2 from :data:`THREAD_MIN_ROWS` rows
            on, where 2 CPUs are there, else 1). Every value gives the same
            numbers, bit for bit: the chunks only evaluate the slot, while the
            calling thread makes the draws for the whole batch and moves the MTs;
            each entry's arithmetic does not depend on the others. (On threads, a
            step that raises on a bad state or decision has made its draws by then;
            on one thread it raises before drawing.)
    """
    shape = tuple(state.task_bits.shape)
    rows = math.prod(shape[:-1])
    if threads is None:
        threads = default_threads(rows)
    elif not isinstance(threads, int | np.integer) or isinstance(threads, bool) or threads < 1:
        raise ValueError(f"threads must be a positive integer or None, got {threads!r}")
    threads = min(int(threads), max(rows, 1))
    if threads == 1 or bk.is_torch(state.uav_pos):  # a batch () has one row
        metrics = evaluate_slot(sc, state, decision)
        return _next_state(sc, state, metrics, _draw(sc, rng, shape)), metrics

    def draw_and_move() -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        draws = _draw(sc, rng, shape)
        return draws, _move(sc, state, draws)

    # the chunks evaluate the slot while this thread draws and moves the MTs
    metrics, (draws, moved) = _evaluate_chunked(sc, state, decision, threads, draw_and_move)
    return _next_state(sc, state, metrics, draws, moved), metrics
