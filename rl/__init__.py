"""Learners on top of :mod:`uavopt`: the HAN encoder (:mod:`rl.han`), HAN-MATD3 and its
baselines (:mod:`rl.config`'s registry, :mod:`rl.learner`), training
(:mod:`rl.train`), learned policies (:mod:`rl.policy`) and the ``uavopt train`` /
``uavopt evaluate`` commands (:mod:`rl.cli`). docs/rl.md describes them."""
