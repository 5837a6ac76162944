"""Test-wide settings.

Hypothesis draws the same examples on every run (``derandomize``), so the default
tier passes or fails the same way on every machine; set ``HYPOTHESIS_PROFILE=explore``
to draw fresh examples when hunting for counter-examples.
"""

import os

from hypothesis import settings

settings.register_profile("repeatable", derandomize=True, database=None)
settings.register_profile("explore")
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
