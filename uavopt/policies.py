"""Heuristic policies (``all_local``, ``greedy``, ``kmeans_hover``) and the one rule
by which every command finds a policy (:func:`resolve_policy`).

**The Policy protocol.** A policy is any callable ``policy(sc, state) -> Decision``
(:data:`Policy`) over the batch shape of ``state``, optionally with ``reset()``
(called at each episode's start by :func:`uavopt.rollout.run_episode`) and
``check(sc)`` (raises ValueError for a scenario it cannot act in). The heuristics
here return decisions that pass :func:`uavopt.check_decision`; they are the
baselines every solver and learner is compared against. A policy that acts on the
PettingZoo environment's per-agent observations and actions becomes one through
:class:`uavopt.env.AgentPolicy`.

**References.** Wherever a command takes a policy (``simulate --policy``,
``evaluate --policy``, ``gap --policy``, ``compare --methods``, ``sweep
--methods``), :func:`resolve_policy` reads the same references: a heuristic's name
(:data:`POLICIES`), a shipped learned policy's name, a run folder, a policy file, or
a Python object ``package.module:attribute`` (a Policy, or a factory called with no
arguments that returns one; the current folder is importable).
"""

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import backend as bk
from .channel import channel_state
from .scenario import Scenario
from .types import Decision, Flight, State

__all__ = [
    "POLICIES",
    "POLICY_SOURCES",
    "Policy",
    "all_local",
    "best_sinr_offload",
    "equal_shares",
    "fly_towards",
    "greedy",
    "hover",
    "is_object_ref",
    "kmeans_centroids",
    "kmeans_high",
    "kmeans_hover",
    "kmeans_target",
    "learned_policy_names",
    "load_learned_policy",
    "load_object_policy",
    "nearest_centre",
    "object_source",
    "policy_tag",
    "resolve_policy",
    "weighted_centres",
]

Policy = Callable[[Scenario, State], Decision]


def hover(sc: Scenario, state: State) -> Flight:
    """Flight that stays in place: speed, heading, pitch all 0, ``(..., N)`` each."""
    z = np.zeros(np.shape(state.uav_pos)[:-1])
    return Flight(z, z.copy(), z.copy())


def equal_shares(
    sc: Scenario, offload: np.ndarray, migrate: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Equal bandwidth and CPU shares for a given offloading/migration pattern.

    Each UAV splits W_n equally among the tasks it serves, W^A_n among the tasks it
    migrates and f_n among the tasks it executes. Unused entries are 0.
    Returns ``bw, bw_mig, cpu``, each ``(..., M)`` [Hz, Hz, cycles/s].
    """
    offload = np.asarray(offload)
    migrate = np.asarray(migrate)
    off = offload >= 0
    mig = off & (migrate >= 0)
    exe = np.where(mig, migrate, offload)
    n = sc.n_uav

    def share(owner: np.ndarray, used: np.ndarray, pool: float) -> np.ndarray:
        onehot = (owner[..., None, :] == np.arange(n)[:, None]) & used[..., None, :]
        counts = onehot.sum(axis=-1)  # (..., N)
        per_task = np.take_along_axis(counts, np.where(used, owner, 0), axis=-1)
        return np.where(used, pool / np.maximum(per_task, 1), 0.0)

    return share(offload, off, sc.bw_uav), share(offload, mig, sc.bw_a2a), share(exe, off, sc.f_uav)


def best_sinr_offload(sc: Scenario, state: State) -> np.ndarray:
    """Each MT to its best-SINR covering UAV, -1 where no UAV covers it. ``(..., M)``."""
    ch = channel_state(sc, state.uav_pos, state.mt_pos)
    sinr = np.where(ch.cover, ch.sinr, -np.inf)
    best = np.argmax(sinr, axis=-2)
    return np.where(ch.cover.any(axis=-2), best, -1).astype(np.int64)


def _decision(sc: Scenario, offload: np.ndarray, flight: Flight) -> Decision:
    migrate = np.full_like(offload, -1)
    bw, bw_mig, cpu = equal_shares(sc, offload, migrate)
    speed, heading, pitch = flight
    return Decision(offload, migrate, bw, bw_mig, cpu, speed, heading, pitch)


def all_local(sc: Scenario, state: State) -> Decision:
    """Every task computed on its MT; UAVs hover."""
    offload = np.full(np.shape(state.task_bits), -1, dtype=np.int64)
    return _decision(sc, offload, hover(sc, state))


def greedy(sc: Scenario, state: State) -> Decision:
    """Each MT to its best-SINR covering UAV (local if none), equal shares, no
    migration; UAVs hover where they are."""
    return _decision(sc, best_sinr_offload(sc, state), hover(sc, state))


def nearest_centre(centres_xy: Any, mt_xy: Any) -> Any:
    """``(..., K, M)`` 1.0 where centre k is the nearest centre to MT m in the plane
    (the first such centre on ties), else 0.0: the assignment step of Lloyd's
    k-means (numpy or torch)."""
    q = bk.asfloat(centres_xy)[..., :2]
    p = bk.asfloat(mt_xy, q)[..., :2]
    d2 = ((q[..., :, None, :] - p[..., None, :, :]) ** 2).sum(-1)  # (..., K, M)
    nearest = d2.argmin(-2)  # (..., M)
    return bk.asfloat(nearest[..., None, :] == bk.arange(q.shape[-2], q)[:, None], q)


def weighted_centres(w: Any, mt_xy: Any, own_xy: Any) -> Any:
    """``(..., K, 2)`` the centroid of the MTs weighted by ``w (..., K, M)``, and
    ``own_xy (..., K, 2)`` where a centre's weights sum to 0 (the update step)."""
    xp = bk.namespace(own_xy)
    count = w.sum(-1)
    sums = w @ bk.asfloat(mt_xy, own_xy)[..., :2]  # (..., K, 2)
    return xp.where(count[..., None] > 0, sums / xp.where(count > 0, count, 1.0)[..., None],
                    own_xy)  # fmt: skip


def kmeans_centroids(mt_xy: Any, init_xy: Any, iters: int = 20, valid: Any = None) -> Any:
    """Lloyd's k-means of MT positions, vectorised over the batch (numpy or torch).

    ``mt_xy (..., M, 2)``, ``init_xy (..., K, 2)`` -> centroids ``(..., K, 2)``.
    Initialised at ``init_xy`` (deterministic); an empty cluster keeps its centroid.
    ``valid (..., M)`` (1 real, 0 padding; default all real) leaves padded MTs out.
    """
    cent = bk.asfloat(init_xy)[..., :2]
    cent = cent.clone() if bk.is_torch(cent) else np.array(cent, float)
    keep = None if valid is None else bk.asfloat(valid, cent)[..., None, :]
    for _ in range(iters):
        w = nearest_centre(cent, mt_xy)
        cent = weighted_centres(w if keep is None else w * keep, mt_xy, cent)
    return cent


def fly_towards(sc: Scenario, uav_pos: np.ndarray, target: np.ndarray) -> Flight:
    """Speed, heading and pitch ``(..., N)`` that move each UAV straight towards
    ``target (..., N, 3)``, at most v_max, stopping on it."""
    delta = np.asarray(target, float) - uav_pos
    horiz = np.hypot(delta[..., 0], delta[..., 1])
    dist = np.hypot(horiz, delta[..., 2])
    speed = np.minimum(sc.v_max, dist / sc.dt)
    heading = np.arctan2(delta[..., 1], delta[..., 0])
    heading = np.where(heading >= np.pi, -np.pi, heading)  # the range is [-π, π)
    pitch = np.arctan2(delta[..., 2], horiz)
    return Flight(speed, heading, pitch)


def kmeans_hover(sc: Scenario, state: State, altitude: float | None = None) -> Decision:
    """UAVs fly to and hover over the k-means centroids of the MTs; greedy offloading.

    Centroids come from Lloyd's k-means of the current MT positions initialised at
    the UAVs' own (x, y), so centroid n belongs to UAV n and the policy needs no
    memory; as MTs move slowly the centroids barely drift and the UAVs hover.
    ``altitude`` defaults to ``z_min`` (the shortest links), which is not the best
    altitude on calibrated-v1: see :func:`kmeans_high`.
    """
    flight = fly_towards(sc, state.uav_pos, kmeans_target(sc, state, altitude))
    return _decision(sc, best_sinr_offload(sc, state), flight)


def kmeans_target(sc: Scenario, state: State, altitude: float | None = None) -> np.ndarray:
    """``(..., N, 3)`` [m] k-means hover's flight target: UAV n's k-means centroid of
    the MTs (:func:`kmeans_centroids` from the UAVs' (x, y)) at ``altitude``, default
    ``z_min``.

    Raises:
        ValueError: ``altitude`` outside [z_min, z_max].
    """
    z = sc.z_min if altitude is None else altitude
    if not sc.z_min <= z <= sc.z_max:
        raise ValueError(f"altitude must lie in [z_min, z_max] = [{sc.z_min}, {sc.z_max}]")
    cent = kmeans_centroids(state.mt_pos[..., :2], state.uav_pos[..., :2])
    return np.concatenate([cent, np.full((*cent.shape[:-1], 1), z)], axis=-1)


def kmeans_high(sc: Scenario, state: State) -> Decision:
    """:func:`kmeans_hover` at ``z_max`` instead of ``z_min``.

    Under SPEC §3's channel the LoS probability rises with the elevation angle faster
    than the path loss grows with the distance, at UAV-MT ranges like calibrated-v1's.
    There, hovering at 120 m instead of 60 m raises the median uplink SINR along the
    heuristic's path by 1.6-3.6 dB (seeds 1000 and 0) and the episode's similarity by
    about 0.007 (docs/history.md). It is a stronger reference than :func:`kmeans_hover`
    for any flight learner.
    """
    return kmeans_hover(sc, state, altitude=sc.z_max)


#: Heuristic policies by name (the CLI's ``--policy``).
POLICIES: dict[str, Policy] = {
    "all-local": all_local,
    "greedy": greedy,
    "kmeans": kmeans_hover,
    "kmeans-high": kmeans_high,
}


#: The entry-point group through which an installed package supplies learned
#: policies by name or path to the evaluation commands (``uavopt compare``, ``gap``,
#: ``sweep``), so that the model and the solvers never import a learner: ``rl``
#: registers ``rl.policy:SOURCE``. An entry is an object with ``names() ->
#: list[str]`` (the names it ships), optionally ``compared() -> list[str]`` (those
#: ``uavopt compare`` plays by default) and ``load(name_or_path) -> policy`` (a
#: :data:`Policy` with ``check(sc)``, which raises ValueError for a scenario it
#: cannot act in; FileNotFoundError or ValueError when it has no such policy).
POLICY_SOURCES = "uavopt.policy_sources"


def _policy_sources() -> list[Any]:
    """The installed sources; one that fails to import is skipped with a warning (the
    heuristics and solvers keep working without it)."""
    import warnings
    from importlib.metadata import entry_points

    sources = []
    for ep in entry_points(group=POLICY_SOURCES):
        try:
            sources.append(ep.load())
        except Exception as exc:  # e.g. torch missing: the learner cannot load
            warnings.warn(
                f"learned-policy source {ep.name!r} ({ep.value}) could not be loaded "
                f"({type(exc).__name__}: {exc}); learned policies are unavailable",
                stacklevel=2,
            )
    return sources


def learned_policy_names() -> list[str]:
    """The learned policies the installed sources ship, by name (``rl``: those in
    ``rl/policies/``)."""
    return sorted({name for source in _policy_sources() for name in source.names()})


def compared_learned_policies() -> list[str]:
    """The shipped learned policies ``uavopt compare`` plays by default: each
    source's ``compared()`` (optional; a source without it: none), in order."""
    out: list[str] = []
    for source in _policy_sources():
        for name in getattr(source, "compared", list)():
            if name not in out:
                out.append(name)
    return out


def load_learned_policy(name_or_path: str) -> Policy:
    """A learned policy by shipped name, run folder or file, from the first installed
    source (:data:`POLICY_SOURCES`) that has it.

    Raises:
        FileNotFoundError: no source has it (each source's reason, or that none is
            installed).
        ValueError: a source has the file, but cannot read it.
    """
    sources = _policy_sources()
    if not sources:
        raise FileNotFoundError(
            f"no learned policy {name_or_path!r}: no package supplies learned policies "
            "(the install's metadata has no uavopt.policy_sources entry point: reinstall, "
            "pip install -e .)"
        )
    reasons = []
    for source in sources:
        try:
            return source.load(name_or_path)
        except FileNotFoundError as exc:
            reasons.append(str(exc))
    raise FileNotFoundError("; ".join(reasons))


#: ``package.module:attribute`` (a dotted attribute path after the colon)
_OBJECT_REF = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")


def is_object_ref(ref: str) -> bool:
    """Whether ``ref`` names a Python object, ``package.module:attribute``."""
    return bool(_OBJECT_REF.match(str(ref)))


def _import_object(ref: str) -> tuple[Any, Any]:
    """``(module, object)`` of ``package.module:attribute`` (the current folder on
    the import path, as ``python -m`` has it)."""
    import importlib
    import os
    import sys

    module_name, attr = str(ref).split(":")
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise FileNotFoundError(f"{ref!r}: cannot import {module_name!r} ({exc})") from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise FileNotFoundError(f"{ref!r}: {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    return module, obj


def _takes_no_arguments(fn: Any) -> bool:
    import inspect

    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return False
    try:
        sig.bind()
    except TypeError:
        return False
    return True


def load_object_policy(ref: str) -> Policy:
    """The policy a ``package.module:attribute`` reference names: the object itself
    when it is a Policy (called as ``policy(sc, state)``), or what it returns when
    called with no arguments (a factory or a class).

    Raises:
        FileNotFoundError: the module or the attribute does not exist.
        ValueError: the object is neither a Policy nor a factory of one.
    """
    _module, obj = _import_object(ref)
    if not callable(obj):
        raise ValueError(f"{ref!r} is a {type(obj).__name__}, not a policy(sc, state) or a factory")
    if _takes_no_arguments(obj):  # a factory (a class with no arguments included)
        obj = obj()
        if not callable(obj):
            raise ValueError(f"{ref!r}() returned a {type(obj).__name__}, not a policy")
    return obj


def object_source(ref: str) -> Path:
    """The source file of the module a ``package.module:attribute`` reference
    imports (its bytes key cached results, :func:`uavopt.cache.policy_file`)."""
    import inspect

    module, _obj = _import_object(ref)
    path = inspect.getsourcefile(module)
    if path is None:
        raise FileNotFoundError(f"{ref!r}: its module has no source file to key results by")
    return Path(path)


def resolve_policy(ref: str, sc: Scenario | None = None) -> Policy:
    """The policy of a reference (the module doc's list): a registered seed-free
    policy's name (:mod:`uavopt.methods`: the heuristics), a
    ``package.module:attribute`` object, or a learned policy (shipped name, run
    folder or file, :func:`load_learned_policy`); checked against ``sc`` when the
    policy has ``check``.

    Raises:
        FileNotFoundError: nothing of that name (the reasons, one line).
        ValueError: a policy that cannot act in ``sc``, or a file that cannot be read.
    """
    from uavopt import methods

    ref = str(ref)
    if methods.is_registered(ref):
        entry = methods.get(ref)
        if not entry.is_policy:
            raise ValueError(
                f"{ref!r} is a {entry.kind} that plans whole episodes (or depends on the "
                "seed), not a policy to play here; run it with uavopt solve or compare"
            )
        return entry.make_policy()
    if ref in POLICIES:
        return POLICIES[ref]
    policy = load_object_policy(ref) if is_object_ref(ref) else load_learned_policy(ref)
    check = getattr(policy, "check", None)
    if sc is not None and check is not None:
        check(sc)
    return policy


def policy_tag(ref: str) -> str:
    """A short label of a reference for tables and file names: the name itself for
    a heuristic, a shipped name or an object; a run folder's name (``_best`` for
    its ``best.pt``); a file's stem."""
    from uavopt import methods

    ref = str(ref)
    if ref in POLICIES or methods.is_registered(ref) or is_object_ref(ref):
        return ref
    p = Path(ref)
    if p.name in ("policy.pt", "best.pt"):
        return p.parent.name + ("_best" if p.name == "best.pt" else "")
    if p.is_dir():
        return p.name
    return p.stem if p.suffix else ref
