"""Multi-agent environments on top of :func:`uavopt.step` (no physics here)."""

from .actions import (
    ActionError,
    ActionLayout,
    RelaxedDecision,
    action_dim,
    decode_actions,
    encode_decision,
    migration_targets,
    relaxed_actions,
)
from .agents import AgentPolicy
from .batched import BatchedEnv, EnvOutput, EnvState
from .observe import HeteroGraph, build_graph, global_state, obs_dim, observe, state_dim
from .parallel import ENVIRONMENTS, UavSemComEnv, make
from .testing import check_env

__all__ = [
    "ENVIRONMENTS",
    "ActionError",
    "ActionLayout",
    "AgentPolicy",
    "BatchedEnv",
    "EnvOutput",
    "EnvState",
    "HeteroGraph",
    "RelaxedDecision",
    "UavSemComEnv",
    "action_dim",
    "build_graph",
    "check_env",
    "decode_actions",
    "encode_decision",
    "global_state",
    "make",
    "migration_targets",
    "obs_dim",
    "observe",
    "relaxed_actions",
    "state_dim",
]
