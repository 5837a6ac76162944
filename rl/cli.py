"""``uavopt train`` and ``uavopt evaluate`` (plugin of the ``uavopt`` command).

Registered through the ``uavopt.commands`` entry point group; the subcommands are
added here as the learners land.
"""

from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add the learner subcommands to the ``uavopt`` command's subparsers."""
