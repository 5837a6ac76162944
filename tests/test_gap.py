"""Per-slot certified gaps along a policy's own trajectory."""

import numpy as np

import uavopt
from solvers.gap import slot_gaps
from uavopt.rollout import run_episode


def test_slot_gaps_of_heuristics_are_certified():
    sc = uavopt.load_scenario("calibrated-v1", n_mt=6)
    for policy in (uavopt.policies.greedy, uavopt.policies.kmeans_hover):
        res = slot_gaps(sc, policy, seed=1, horizon=4)
        ok = res.policy_semantic_ok & np.array([s != "infeasible" for s in res.status])
        # where the policy meets δ_th it is a feasible point of the slot problem
        assert np.all(res.bound[ok] <= res.best_cost[ok] + 1e-9)
        assert np.all(res.best_cost[ok] <= res.policy_cost[ok] + 1e-9)
        s = res.summary()
        assert s["gap"] >= -1e-9 and s["slots"] == int(ok.sum())
        # the episode follows the policy: its costs are those of run_episode
        ep = run_episode(sc, policy, 1, 4)
        np.testing.assert_allclose(res.policy_cost.sum(), ep.summary["cost"], rtol=1e-12)
