"""The torch backend (the same code on tensors) equals the numpy model."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uavopt
from tests.helpers import random_decision, random_state

torch = pytest.importorskip("torch")
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    preset=st.sampled_from(["calibrated-v1", "paper-v1"]),
    device=st.sampled_from(DEVICES),
)
def test_step_on_tensors_equals_numpy(seed, preset, device):
    sc = uavopt.load_scenario(preset, area_side=300.0)  # MTs reach the walls
    rng = np.random.default_rng(seed)
    state = random_state(sc, rng, (5,))
    dec = random_decision(sc, state, rng)
    nxt, m = uavopt.step(sc, state, dec, np.random.default_rng(seed))
    nxt_t, m_t = uavopt.step(sc, state.to(device), dec.to(device), np.random.default_rng(seed))
    assert m_t.cost.device.type == device and m_t.cost.dtype == torch.float64
    for (k, a), (_, b) in zip(m.to()._items(), m_t.to()._items(), strict=True):
        if k == "violations":
            for name in a:
                np.testing.assert_array_equal(a[name], b[name], err_msg=name)
        else:
            # 1e-11: torch's and numpy's pow/exp differ in the last bits (the semantic
            # similarity of paper-v1 once reached 2.2e-12 relative)
            np.testing.assert_allclose(b, a, rtol=1e-11, atol=0, err_msg=k)
    for (k, a), (_, b) in zip(nxt._items(), nxt_t.to()._items(), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12, err_msg=k)


def test_reset_on_a_device_gives_the_same_numbers():
    sc = uavopt.load_scenario()
    a = uavopt.reset(sc, np.random.default_rng(7), (3,))
    b = uavopt.reset(sc, np.random.default_rng(7), (3,), device="cpu")
    assert isinstance(b.uav_pos, torch.Tensor) and b.t.dtype == torch.int64
    np.testing.assert_array_equal(b.to().uav_pos, a.uav_pos)
