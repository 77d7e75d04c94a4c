#!/usr/bin/env bash
# One memory arm of the main job trained at another budget (steps x windows per step, Adam lr), then
# evaluated like the main job's plain evaluation (T1-T3, 50 episodes, seeds 100000-100049, the same noise). It runs
# recipes/demo.py itself with the other arms removed, so every train.py / evaluate.py override is the main job's
# (demo.train_job, demo.evaluations), on a finished job's demo store (linked, not collected again). Compare with
# the same arm's row of that job (docs/experiments/main_job_budget.md, "Fewer, larger batches" and "Fewer steps at
# a larger learning rate"); benchmarks/batch_cost.py measures step costs.
#   bash scripts/memory_arm_budget.sh DEMO_OUT_DIR [OUT_DIR]     # DEMO_OUT_DIR: a finished make demo's out_dir
#   STEPS=1500 BATCH=8 LR=2e-3 LABEL=recast_s1500_lr2e-3 bash scripts/memory_arm_budget.sh runs/demo runs/exp_budget
# Defaults: 1,250 x 16 at lr 1e-3, ARM=recast (the "fewer, larger batches" run); ARM=layer_local for the other
# memory arm, ARM=recast_paper for the paper-recipe arm (its budget is the `paper` entry), ARM=matched_base or
# ARM=oracle for a memoryless arm (the `memory` entry, its recipe in demo.yaml; the oracle's privileged store is linked too).
# RECIPE=memory trains the arm with another recipe than its own (its budget is that recipe's entry), COMPILE=true
# through train.py's compile_step. Output: OUT_DIR/LABEL/ (the arm in runs/memory/ARM/, its evaluation in
# evaluations/memory/<plain|privileged>/ARM/).
set -euo pipefail
demo=${1:?the out_dir of a finished main job (its demos/ store is reused)}
out=${2:-runs/exp_larger_batches}
steps=${STEPS:-1250}
batch=${BATCH:-16}
lr=${LR:-1e-3}
arm=${ARM:-recast}
label=${LABEL:-recast_b16}
python=${PYTHON:-python}
case "$arm" in
    recast | layer_local) recipe=memory ;;
    recast_paper) recipe=paper ;;
    matched_base | oracle) recipe=memory ;;
    *) echo "ARM=$arm is invalid: expected recast, layer_local, recast_paper, matched_base or oracle (an arm of recipes/configs/demo.yaml)" >&2
       exit 2 ;;
esac
arm_overrides=()
if [[ -n ${RECIPE:-} ]]; then
    case "$RECIPE" in
        decision | memory | paper) recipe=$RECIPE; arm_overrides+=("arms.$arm.recipe=$RECIPE") ;;
        *) echo "RECIPE=$RECIPE is invalid: expected decision, memory or paper (recipes/configs/recipe/)" >&2; exit 2 ;;
    esac
fi
[[ -z ${COMPILE:-} ]] || arm_overrides+=("++arms.$arm.compile_step=$COMPILE")
removed=()
for other in recast layer_local recast_paper matched_base oracle; do
    [[ $other == "$arm" ]] || removed+=("~arms.$other")
done
mkdir -p "$out/$label"
ln -sfn "$(realpath "$demo/demos")" "$out/$label/demos"
[[ $arm != oracle ]] || ln -sfn "$(realpath "$demo/demos_privileged")" "$out/$label/demos_privileged"
"$python" recipes/demo.py out_dir="$out/$label" "${removed[@]}" "reset_arms=[]" videos=0 "${arm_overrides[@]}" \
    "training_sets.memory.budgets.$recipe={steps: $steps, windows: $batch, lr: $lr}"
