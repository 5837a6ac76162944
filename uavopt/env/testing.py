"""Conformance checks for users' and our own environments: ``check_env``."""

from typing import Any

import numpy as np

from .. import backend as bk
from ..slot import check_decision

__all__ = ["check_env"]


def _finite(name: str, x: Any) -> None:
    if not bk.all_finite(bk.asfloat(x) if not bk.is_torch(x) else x.double()):
        raise AssertionError(f"{name} holds non-finite values")


def _same(a: Any, b: Any, what: str) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), f"{what}: keys differ"
        for k in a:
            _same(a[k], b[k], f"{what}[{k}]")
        return
    if isinstance(a, tuple):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{what}[{i}]")
        return
    if not np.array_equal(bk.to_numpy(a), bk.to_numpy(b)):
        raise AssertionError(f"two environments with one seed differ in {what}")


def _check_parallel(env: Any, steps: int, seed: int) -> None:
    from pettingzoo.test import parallel_api_test

    twin = env.fresh()
    parallel_api_test(env.fresh(), num_cycles=steps)
    runs = []
    for e in (env, twin):
        obs, _ = e.reset(seed=seed)
        for agent in e.agents:
            e.action_space(agent).seed(seed + e.possible_agents.index(agent))
        trace = [obs]
        for _ in range(steps):
            if not e.agents:
                break
            actions = {a: e.action_space(a).sample() for a in e.agents}
            raw = np.stack([actions[a] for a in e.possible_agents]).astype(float)
            check_decision(e.scenario, e.core.state, e.core.decode(raw))
            out = e.step(actions)
            obs, rew = out[0], out[1]
            for agent, o in obs.items():
                _finite(f"observation of {agent}", o)
                if not e.observation_space(agent).contains(o):
                    raise AssertionError(f"observation of {agent} lies outside its space")
            for agent, r in rew.items():
                _finite(f"reward of {agent}", r)
            _finite("state()", e.state())
            trace.append(out[:4])
        runs.append(trace)
    _same(tuple(map(tuple, runs[0])), tuple(map(tuple, runs[1])), "their episodes")


def _check_batched(env: Any, steps: int, seed: int) -> None:
    from .observe import obs_dim, state_dim
    from .parallel import OBS_BOUND

    sc = env.scenario
    twin = env.fresh()
    runs = []
    for e in (env, twin):
        rng = np.random.default_rng(seed)
        out = e.reset(seed=seed)
        trace = [(out.obs, out.state)]
        for _ in range(steps):
            assert tuple(out.obs.shape) == (*e.batch, sc.n_uav, obs_dim(sc)), "obs shape"
            assert tuple(out.state.shape) == (*e.batch, state_dim(sc)), "state shape"
            for name, x in [("obs", out.obs), ("state", out.state), *out.graph._asdict().items()]:
                _finite(name, x)
            bound = OBS_BOUND  # the box of the PettingZoo observation spaces
            if float(abs(out.obs).max()) > bound or float(abs(out.state).max()) > bound:
                raise AssertionError(f"observations leave the box [-{bound}, {bound}]")
            raw = rng.uniform(-1.0, 1.0, (*e.batch, sc.n_uav, e.layout.dim))
            if e.device is not None:
                raw = bk.to_backend(raw, e.device)
            decision = e.decode(raw)
            check_decision(sc, e.state, decision)
            out, reward, _term, trunc, _info = e.step(raw)
            _finite("reward", reward)
            trace.append((out.obs, reward, trunc))
        runs.append(trace)
    _same(tuple(map(tuple, runs[0])), tuple(map(tuple, runs[1])), "their episodes")


def check_env(env: Any, steps: int = 50, seed: int = 0) -> None:
    """Check an environment of :mod:`uavopt.env`; raise ``AssertionError`` on a fault.

    For a PettingZoo env: PettingZoo's ``parallel_api_test``; for a batched env:
    output shapes. For both: everything returned is finite, observations lie in
    their spaces, the executed decisions meet every constraint (so the encoding
    cannot produce an invalid one), and two environments reset with one seed give
    identical episodes over ``steps`` slots (the second one is ``env.fresh()``, a new
    environment of the same configuration). The environment is left reset.
    """
    from .batched import BatchedEnv
    from .parallel import UavSemComEnv

    if isinstance(env, UavSemComEnv):
        _check_parallel(env, steps, seed)
    elif isinstance(env, BatchedEnv):
        _check_batched(env, steps, seed)
    else:
        raise TypeError(f"check_env takes a uavopt environment, got {type(env).__name__}")
