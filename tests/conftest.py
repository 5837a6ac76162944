"""Test-wide settings.

Hypothesis draws the same examples on every run (``derandomize``), so the default
tier passes or fails the same way on every machine; set ``HYPOTHESIS_PROFILE=explore``
to draw fresh examples when hunting for counter-examples. ``uavopt`` is imported
first, so that numpy loads with the CPU kernels pinned as in the ``uavopt`` command
(:mod:`uavopt.kernels`).
"""

import os

# before anything imports numpy: the tests run the CPU kernels the ``uavopt`` command
# runs (uavopt.kernels), so in-process numbers equal a subprocess's
import uavopt  # noqa: F401  # isort: skip
from hypothesis import settings

settings.register_profile("repeatable", derandomize=True, database=None)
settings.register_profile("explore")
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
