"""ABG semantic similarity (SPEC section 5)."""

import numpy as np

from . import backend as bk
from .scenario import Scenario

__all__ = ["abg_similarity"]


def abg_similarity(sc: Scenario, sinr: np.ndarray) -> np.ndarray:
    """δ = clip(g1 - g2 / (1 + (g3 r)^g4), 0, g1) for a linear SINR ``r`` (any shape).

    **[decision]** (``similarity_clip``): the clip at 0, since with the paper's
    constants the curve is negative for r < ~0.17. ``r = inf`` gives g1.
    """
    r = bk.asfloat(sinr)
    delta = sc.abg_g1 - sc.abg_g2 / (1.0 + (sc.abg_g3 * r) ** sc.abg_g4)
    if sc.similarity_clip:
        delta = bk.namespace(delta).clip(delta, 0.0, sc.abg_g1)
    return delta
