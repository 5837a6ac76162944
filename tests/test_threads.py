"""``step`` on threads and the batch-last distances give the same bits as one pass."""

import numpy as np
import pytest

import uavopt
from tests.helpers import random_decision, random_state
from uavopt import slot
from uavopt.channel import BATCH_LAST_MIN_ROWS, channel_state


def _leaves(obj):
    out = []
    for k, v in obj._items():
        if isinstance(v, dict):
            out += [(f"{k}.{n}", v[n]) for n in sorted(v)]
        else:
            out.append((k, v))
    return out


def _assert_same_bits(a, b):
    for (k, x), (_, y) in zip(_leaves(a), _leaves(b), strict=True):
        assert x.shape == y.shape and x.dtype == y.dtype, k
        np.testing.assert_array_equal(x, y, err_msg=k)


@pytest.mark.parametrize("preset", ["calibrated-v1", "paper-v1"])
@pytest.mark.parametrize("batch", [(7,), (3, 5), (2,)])
def test_threaded_step_equals_one_pass_bit_for_bit(preset, batch):
    """Split into 2 or 3 chunks on threads, step returns exactly the one-pass result
    (random decisions, constraint breaks included; small area: MTs hit walls)."""
    sc = uavopt.load_scenario(preset, area_side=200.0, mt_speed_mean=8.0)
    rng = np.random.default_rng(5)
    state = random_state(sc, rng, batch)
    dec = random_decision(sc, state, rng)
    want = uavopt.step(sc, state, dec, np.random.default_rng(9), threads=1)
    for threads in (2, 3):
        got = uavopt.step(sc, state, dec, np.random.default_rng(9), threads=threads)
        _assert_same_bits(got[0], want[0])
        _assert_same_bits(got[1], want[1])


def test_step_default_threads_kick_in_and_agree():
    """Above THREAD_MIN_ROWS the default splits the batch; the numbers do not move."""
    sc = uavopt.load_scenario()
    rng = np.random.default_rng(0)
    rows = slot.THREAD_MIN_ROWS
    state = uavopt.reset(sc, rng, (rows,))
    dec = uavopt.policies.greedy(sc, state)
    assert slot.default_threads(rows - 1) == 1
    assert slot.default_threads(rows) in (1, 2)
    a = uavopt.step(sc, state, dec, np.random.default_rng(1))
    b = uavopt.step(sc, state, dec, np.random.default_rng(1), threads=1)
    _assert_same_bits(a[0], b[0])
    _assert_same_bits(a[1], b[1])


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_step_rejects_bad_threads(bad):
    sc = uavopt.load_scenario()
    state = uavopt.reset(sc, np.random.default_rng(0), (4,))
    dec = uavopt.policies.all_local(sc, state)
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        uavopt.step(sc, state, dec, np.random.default_rng(0), threads=bad)


def test_threaded_step_errors_name_the_whole_batch():
    sc = uavopt.load_scenario()
    state = uavopt.reset(sc, np.random.default_rng(0), (6,))
    dec = uavopt.policies.all_local(sc, state)
    with pytest.raises(uavopt.DecisionError, match=r"expected \(6, 3\)"):
        uavopt.step(
            sc, state, dec.replace(speed=dec.speed[:, :2]), np.random.default_rng(0), threads=2
        )
    bad = state.replace(mt_vel=np.where(np.arange(10) == 3, np.nan, state.mt_vel))
    with pytest.raises(ValueError, match=r"State\.mt_vel holds non-finite"):
        uavopt.step(sc, bad, dec, np.random.default_rng(0), threads=2)


@pytest.mark.parametrize("preset", ["calibrated-v1", "paper-v1"])
def test_batch_last_distances_give_the_bits_of_one_entry(preset):
    """From BATCH_LAST_MIN_ROWS rows on the distances run batch-last; every entry
    still gets the bits it gets alone (channel and slot, both interference models)."""
    for interference in ("orthogonal", "coverage"):
        sc = uavopt.load_scenario(preset, interference=interference)
        rng = np.random.default_rng(3)
        rows = BATCH_LAST_MIN_ROWS + 3
        state = random_state(sc, rng, (rows,))
        dec = random_decision(sc, state, rng)
        ch = channel_state(sc, state.uav_pos, state.mt_pos)
        metrics = uavopt.evaluate_slot(sc, state, dec)
        for i in (0, rows // 2, rows - 1):
            one = channel_state(sc, state.uav_pos[i], state.mt_pos[i])
            for name, got in ch._asdict().items():
                np.testing.assert_array_equal(got[i], getattr(one, name), err_msg=name)
            alone = uavopt.evaluate_slot(sc, state.index(i), dec.index(i))
            _assert_same_bits(metrics.index(i), alone)


def test_threaded_step_works_in_a_forked_child():
    """A child forked after the parent used the thread pool gets its own pool (the
    inherited one has no threads and would hang)."""
    import multiprocessing as mp

    sc = uavopt.load_scenario()
    state = uavopt.reset(sc, np.random.default_rng(0), (8,))
    dec = uavopt.policies.greedy(sc, state)
    want = uavopt.step(sc, state, dec, np.random.default_rng(1), threads=2)[1].reward
    ctx = mp.get_context("fork")
    with ctx.Pool(1) as pool:
        got = pool.apply_async(_child_reward, (state, dec)).get(timeout=60)
    np.testing.assert_array_equal(got, want)


def _child_reward(state, dec):
    sc = uavopt.load_scenario()
    return uavopt.step(sc, state, dec, np.random.default_rng(1), threads=2)[1].reward


def test_violation_counts_are_separate_arrays():
    """The all-zero counts of unbroken constraints are separate arrays: changing one
    leaves the others alone."""
    sc = uavopt.load_scenario()
    state = uavopt.reset(sc, np.random.default_rng(0), (3,))
    m = uavopt.evaluate_slot(sc, state, uavopt.policies.all_local(sc, state))
    zeros = [k for k, v in m.violations.items() if not v.any()]
    assert len(zeros) > 2
    m.violations[zeros[0]] += 1
    assert not any(m.violations[k].any() for k in zeros[1:])
