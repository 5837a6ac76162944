"""``uavopt solve``: horizon solvers from the command line (plugin of ``uavopt``)."""

from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add ``solve`` to the ``uavopt`` command's subparsers."""
