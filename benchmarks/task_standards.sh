#!/usr/bin/env bash
# The task-suite standards for the eight tasks of issue 14 (expert, oracle, random, keyframe F1, throughput);
# docs/results/task_suite/ holds its outputs and benchmarks/task_standards_summary.py turns them into a table.
# Usage: bash benchmarks/task_standards.sh REPO OUT [part...]; parts: expert expert_visual oracle random f1 throughput
# (the 16-episode place_cups / stack_blocks rerun: benchmarks/demo_throughput.py --tasks T --episodes 16, two rounds)
set -uo pipefail
REPO=$1; OUT=$2; shift 2; PARTS=${*:-expert oracle random f1 expert_visual throughput}
mkdir -p "$OUT"; cd "$REPO"; export PY=$REPO/.venv/bin/python OUT
NEW="drag_stick hockey place_wine_at_rack_location put_groceries_in_cupboard place_cups empty_dishwasher light_bulb_in sweep_to_dustpan_of_size"
factors() { $PY -c "
from tgm.sim.tasks import get_task; from tgm.sim.perturb import SINGLE_FACTORS
t=get_task('$1'); print(' '.join([f for f in SINGLE_FACTORS if f not in t.unsupported_factors]+['all_factors']))" 2>/dev/null; }
export -f factors
for part in $PARTS; do case $part in
expert)   # scripted expert on training seeds 0-49: unperturbed and the factors that change the physics
  echo $NEW | tr ' ' '\n' | xargs -P 2 -I{} bash -c '[ -s "$OUT/expert_{}.json" ] || $PY benchmarks/expert_sweep.py --tasks {} --seeds 50 --perturbations mo_size ro_size distractor all_factors > "$OUT/expert_{}.json" 2> "$OUT/expert_{}.err"' ;;
expert_visual)   # the visual-only factors (their own random stream: the physics should be that of the unperturbed seed)
  echo $NEW | tr ' ' '\n' | xargs -P 2 -I{} bash -c '[ -s "$OUT/expertv_{}.json" ] || $PY benchmarks/expert_sweep.py --tasks {} --seeds 50 --perturbations $(factors {} | tr " " "\n" | grep -v "mo_size\|ro_size\|distractor\|all_factors" | tr "\n" " ") > "$OUT/expertv_{}.json" 2> "$OUT/expertv_{}.err"' ;;
oracle)   # the oracle through the evaluator on the 25 test seeds: RLBench (unperturbed) and COLOSSEUM (every setting)
  $PY -m tgm.cli eval --policy oracle --suite rlbench --tasks ${NEW// /,} --episodes 25 --repeats 1 --split test --workers 2 --out "$OUT/oracle_rlbench" > "$OUT/oracle_rlbench.log" 2>&1
  $PY -m tgm.cli eval --policy oracle --suite colosseum --tasks ${NEW// /,} --episodes 25 --repeats 1 --split test --workers 2 --out "$OUT/oracle_colosseum" > "$OUT/oracle_colosseum.log" 2>&1 ;;
random)
  $PY -m tgm.cli eval --policy random --suite rlbench --tasks ${NEW// /,} --episodes 10 --repeats 1 --split test --workers 1 --out "$OUT/random10" > "$OUT/random10.log" 2>&1 ;;
f1)       # expert vs RLBench-heuristic keyframes on 8 recorded demos per task
  $PY -m tgm.cli demos generate --tasks ${NEW// /,} --episodes 8 --workers 1 --out "$OUT/demos" > "$OUT/demos.log" 2>&1
  $PY -c "import json,sys; from tgm.data.keyframes import store_keyframe_agreement as a; print(json.dumps(a(sys.argv[1])))" "$OUT/demos" > "$OUT/f1.json" ;;
throughput)   # every task, one after another in one run (the 2x-slowest standard compares them)
  for t in $($PY -c "from tgm.sim.tasks import TASK_NAMES; print(' '.join(TASK_NAMES))" 2>/dev/null); do
    [ -s "$OUT/throughput_$t.json" ] || $PY benchmarks/demo_throughput.py --tasks $t --episodes 6 > "$OUT/throughput_$t.json" 2>/dev/null; done ;;
esac; done
echo done $PARTS
