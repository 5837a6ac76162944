"""A policy that acts on the PettingZoo environment's observations, as a Policy.

:class:`AgentPolicy` wraps a function from per-agent observations to per-agent
actions (what a policy trained on :class:`uavopt.env.UavSemComEnv` by any library
computes) into the Policy protocol ``policy(sc, state) -> Decision`` of
:mod:`uavopt.policies`, so that every command (``simulate``, ``evaluate``,
``compare``, ``gap``, ``sweep``) and every bound scores it like the built-in ones::

    from uavopt.env import AgentPolicy

    def act(obs):  # {"uav_0": (obs_dim,) float32, ...} -> {"uav_0": (action_dim,), ...}
        return {agent: my_network(o) for agent, o in obs.items()}

    policy = AgentPolicy(act)  # then, e.g. in mypkg/mymod.py:  policy = AgentPolicy(act)
    # uavopt compare --methods kmeans-high,mpc,mypkg.mymod:policy

The observations are those the environment shows (:func:`uavopt.env.observe.
observe`, float32), with the UAVs' velocity over the last slot taken from the
previous call's positions (0 at an episode's first slot), and the actions are
decoded as the environment decodes them (:func:`uavopt.env.actions.decode_actions`,
its default :class:`~uavopt.env.ActionLayout`): an episode of ``run_episode`` with
it is the environment's episode with the same seed (tested).
"""

from collections.abc import Callable
from typing import Any

import numpy as np

from ..channel import channel_state
from ..scenario import Scenario
from ..types import Decision, State
from .actions import ActionError, ActionLayout, decode_actions
from .observe import observe

__all__ = ["AgentPolicy"]


class AgentPolicy:
    """A per-agent act function as a Policy (see the module doc).

    Args:
        act: ``act(obs) -> actions``, ``obs`` a dict ``{"uav_n": (..., obs_dim)
            float32}`` over the agents, ``actions`` a dict with an array of
            ``action_dim`` entries in [-1, 1] for every agent (unbatched states give
            unbatched arrays).
        layout: the action decoding (default the environment's own).
    """

    def __init__(
        self,
        act: Callable[[dict[str, np.ndarray]], dict[str, Any]],
        layout: ActionLayout | None = None,
    ) -> None:
        self.act = act
        self.layout = layout
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous positions (the next slot is an episode's first)."""
        self._prev = None

    def __call__(self, sc: Scenario, state: State) -> Decision:
        pos = np.asarray(state.uav_pos, dtype=float)
        vel = np.zeros_like(pos)
        start = np.asarray(state.t) == 0
        if self._prev is not None and self._prev.shape == pos.shape:
            vel = np.where(start[..., None, None], 0.0, (pos - self._prev) / sc.dt)
        self._prev = pos.copy()
        channel = channel_state(sc, state.uav_pos, state.mt_pos)
        obs = np.asarray(observe(sc, state, channel, vel), dtype=np.float32)
        agents = [f"uav_{n}" for n in range(sc.n_uav)]
        actions = self.act({a: obs[..., i, :] for i, a in enumerate(agents)})
        missing = [a for a in agents if a not in actions]
        if missing:
            raise ActionError(f"the act function gave no action for {', '.join(missing)}")
        raw = np.stack([np.asarray(actions[a], dtype=float) for a in agents], axis=-2)
        layout = self.layout or ActionLayout(sc.n_uav, sc.n_mt)
        return decode_actions(sc, state, raw, channel, layout)
