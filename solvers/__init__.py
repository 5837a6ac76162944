"""Model-based solvers on top of :mod:`uavopt` (per-slot allocation, exact slot
solver, NSGA-II, CasADi planner, MPC). Nothing is exported yet: the solvers land
with their own issues; this package only reserves the import name."""
