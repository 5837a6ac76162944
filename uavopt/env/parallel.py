"""The PettingZoo ``ParallelEnv`` of one scenario, and the registry of versioned names.

Agents ``uav_0 ... uav_{N-1}``; observation and action spaces are Gymnasium boxes
(float32): observations in [-:data:`OBS_BOUND`, OBS_BOUND], actions in [-1, 1]
(layout in :mod:`uavopt.env.actions`). Every agent receives the team reward r(t).
An episode ends by truncation at the horizon; there are no terminal states.
"""

import functools
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ..scenario import Scenario, load_scenario
from .actions import action_dim
from .batched import BatchedEnv
from .observe import obs_dim, state_dim

__all__ = ["ENVIRONMENTS", "OBS_BOUND", "UavSemComEnv", "make"]

#: Bound of the observation boxes; normalised features stay well inside it.
OBS_BOUND = 10.0


class UavSemComEnv(ParallelEnv):
    """Semantic-communication multi-UAV edge computing as a PettingZoo parallel env.

    Args:
        scenario: a :class:`~uavopt.Scenario`, preset name or TOML path.
        horizon: slots per episode (default the scenario's T).
        **overrides: scenario parameters by name, e.g. ``n_mt=14``.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "uavopt_semcom_mec_v1",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: Scenario | str = "calibrated-v1",
        horizon: int | None = None,
        **overrides: Any,
    ) -> None:
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.scenario = sc.replace(**overrides) if overrides else sc
        #: the unbatched :class:`BatchedEnv` underneath (its state, decode, ...)
        self.core = BatchedEnv(self.scenario, num_envs=None, horizon=horizon)
        self._horizon = horizon
        self.possible_agents = [f"uav_{n}" for n in range(self.scenario.n_uav)]
        self.agents: list[str] = []
        self.render_mode = None
        self._out: Any = None

    def fresh(self) -> "UavSemComEnv":
        """A new environment of the same configuration, with an unseeded generator."""
        return UavSemComEnv(self.scenario, horizon=self._horizon)

    @functools.cache  # noqa: B019 - one space object per agent, as the API asks
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-OBS_BOUND, OBS_BOUND, (obs_dim(self.scenario),), np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (action_dim(self.scenario),), np.float32)

    @property
    def state_space(self) -> spaces.Box:
        return spaces.Box(-OBS_BOUND, OBS_BOUND, (state_dim(self.scenario),), np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        obs = self._out.obs.astype(np.float32)
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        self._out = self.core.reset(seed=seed)
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("the episode is over: call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for agent(s) {', '.join(missing)}")
        raw = np.stack([np.asarray(actions[a], dtype=float) for a in self.possible_agents])
        out, reward, _term, trunc, info = self.core.step(raw)
        self._out = info.get("final", out)
        r = float(reward[0])
        done = bool(trunc)
        m = info["metrics"]
        slot_info = {
            "cost": float(m.cost),
            "similarity": float(m.similarity),
            "latency": float(m.latency_total),
            "energy": float(m.energy_total),
        }
        obs = self._obs()
        rewards = dict.fromkeys(self.agents, r)
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, done)
        infos = {a: dict(slot_info) for a in self.agents}
        if done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state (float32)."""
        return self._out.state.astype(np.float32)

    def close(self) -> None:
        pass


#: Registered environments by versioned name; a change of semantics bumps the version.
ENVIRONMENTS: dict[str, Callable[..., Any]] = {
    "uavopt/SemComMEC-v1": UavSemComEnv,
    "uavopt/SemComMEC-batched-v1": BatchedEnv,
}


def make(env_id: str, **kwargs: Any) -> Any:
    """An environment by its registered name, e.g. ``make("uavopt/SemComMEC-v1")``."""
    if env_id not in ENVIRONMENTS:
        raise KeyError(f"unknown environment {env_id!r}; registered: {', '.join(ENVIRONMENTS)}")
    return ENVIRONMENTS[env_id](**kwargs)
