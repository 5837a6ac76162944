#!/usr/bin/env bash
# The uavopt-v6 comparison table of RESULTS.md §13 (issue 13): every registered
# algorithm x 5 training seeds, 20 000 transitions each (evaluated every 5 000),
# tested on seeds 0-4. 20 000, not the earlier tables' 60 000: in all 25 v5 and v6
# 60 000-transition runs the best evaluation by 20 000 was within 0.092 of the run's
# best (RESULTS.md §13), and 50 runs of 60 000 do not fit this machine in a session or two.
#
#   bash benchmarks/rl_table_v6.sh            # one worker; start a second one
#                                             # 15 s later to use both cores
#
# Runs train into runs/cmp20k (checkpoints; lost with a fresh checkout) and each
# finished run's CSVs and curve are copied to benchmarks/rl_outputs/cmp20k, which
# is committed: runs found there are skipped, so a fresh checkout resumes the rest.
# RUNS= and DONE= move those two folders (e.g. when the script runs from a frozen
# worktree: DONE=/work/main/benchmarks/rl_outputs/cmp20k).
# Two workers split the list by run-folder locks (benchmarks/rl_curves.py).
# Order: the seeds that complete the comparisons of record first.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
RUNS=${RUNS:-runs/cmp20k}
DONE=${DONE:-benchmarks/rl_outputs/cmp20k}
run() {  # ALGOS SEEDS
  python benchmarks/rl_curves.py run --steps 20000 --eval-every 5000 \
    --preset uavopt-v6 --algos "$1" --seeds "$2" --test-seeds 0-4 \
    --out "$RUNS" --done "$DONE"
}
run han-matd3 0-4
run matd3,slot-han-matd3,maddpg,masac,han-matd3-no-het,han-matd3-no-fusion,hybrid-han-matd3 0-4
# taught-han-matd3 has no v6 form (its centroid flight contradicts the flight prior)
run taught-slot-han-matd3 0-4
# the slot hybrids completed exactly, as MPC is (test_exact.csv; 5 min a run beside
# two other jobs): issue 13's 2 % target is measured against MPC's exact completion
python benchmarks/rl_curves.py exact --algos slot-han-matd3,taught-slot-han-matd3 \
  --preset uavopt-v6 --seeds 0-4 --test-seeds 0-4 --out "$RUNS" --done "$DONE"
