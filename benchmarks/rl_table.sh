#!/usr/bin/env bash
# The learners' comparison of RESULTS.md ("The learners"): every registered algorithm
# under the uavopt-v6 preset x 5 training seeds, 20 000 transitions each (evaluated
# every 5 000), the selected policy tested on the unseen seeds 0-4, and the slot
# hybrids also tested with MPC's exact completion. 20 000 transitions: in the 25
# uavopt-v5/v6 runs of 60 000 transitions, the best evaluation by 20 000 was within
# 0.092 of the run's best.
#
#   bash benchmarks/rl_table.sh            # one worker; start a second one 15 s later
#                                          # to use both cores
#   python benchmarks/results_tables.py    # then rebuild RESULTS.md's tables
#
# Runs train into $RUNS (checkpoints; not committed) and each finished run's CSVs are
# copied to $DONE (benchmarks/results/learners, committed): runs found there are
# skipped, so a fresh checkout resumes the rest. Two workers split the list by
# run-folder locks (benchmarks/rl_curves.py).
#
# Every budget is a variable, so that a tiny run checks the pipeline
# (tests/test_benchmarks.py): STEPS, EVAL_EVERY, SEEDS, TEST_SEEDS, ALGOS (the pure
# learners and hybrids), TAUGHT (the solver-taught ones), EXACT (the slot hybrids
# completed exactly; empty: none), RUNS, DONE.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
RUNS=${RUNS:-runs/cmp20k}
DONE=${DONE:-benchmarks/results/learners}
STEPS=${STEPS:-20000}
EVAL_EVERY=${EVAL_EVERY:-5000}
SEEDS=${SEEDS:-0-4}
TEST_SEEDS=${TEST_SEEDS:-0-4}
ALGOS=${ALGOS:-han-matd3,matd3,slot-han-matd3,maddpg,masac,han-matd3-no-het,han-matd3-no-fusion,hybrid-han-matd3}
# taught-han-matd3 has no v6 form (its centroid flight contradicts the flight prior)
TAUGHT=${TAUGHT-taught-slot-han-matd3}
EXACT=${EXACT-slot-han-matd3,taught-slot-han-matd3}
run() {  # ALGOS
  python benchmarks/rl_curves.py run --steps "$STEPS" --eval-every "$EVAL_EVERY" \
    --preset uavopt-v6 --algos "$1" --seeds "$SEEDS" --test-seeds "$TEST_SEEDS" \
    --out "$RUNS" --done "$DONE"
}
run "$ALGOS"
[ -z "$TAUGHT" ] || run "$TAUGHT"
# the slot hybrids completed exactly, as MPC is (test_exact.csv; about 5 min a run)
if [ -n "$EXACT" ]; then
  python benchmarks/rl_curves.py exact --algos "$EXACT" --preset uavopt-v6 \
    --seeds "$SEEDS" --test-seeds "$TEST_SEEDS" --out "$RUNS" --done "$DONE"
fi
