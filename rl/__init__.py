"""Learners on top of :mod:`uavopt` (HAN encoder, HAN-MATD3 and its baselines).
Nothing is exported yet: the learners land with their own issues; this package only
reserves the import name."""
