#!/usr/bin/env bash
# Issue 12: one memory arm of the main job trained at another budget (steps x windows per step, Adam lr; everything
# else as recipes/demo.py passes it), then evaluated like the main job's plain evaluation (T1-T3, 50 episodes, seeds
# 100000-100049, the same noise). Compare with the same arm's row of the same store's main job (docs/results.md,
# "Fewer, larger batches" and "Fewer steps at a larger learning rate"); scripts/batch_cost.py measures step costs.
#   bash scripts/memory_arm_budget.sh DEMO_OUT_DIR [OUT_DIR]     # DEMO_OUT_DIR: a finished make demo's out_dir
#   STEPS=1500 BATCH=8 LR=2e-3 LABEL=recast_s1500_lr2e-3 bash scripts/memory_arm_budget.sh runs/demo runs/exp_budget
# Defaults: 1,250 x 16 at lr 1e-3, memory=shared (the "fewer, larger batches" run). MEMORY=layer_local for that arm.
set -euo pipefail
demo=${1:?the out_dir of a finished main job (its demos/ store is reused)}
out=${2:-runs/exp_larger_batches}
steps=${STEPS:-1250}
batch=${BATCH:-16}
lr=${LR:-1e-3}
memory=${MEMORY:-shared}
label=${LABEL:-recast_b16}
python=${PYTHON:-python}
tasks='{ButtonSequence-T1: sequence, ButtonSequence-T2: sequence, ButtonSequence-T3: sequence}'
"$python" recipes/train.py data="$demo/demos" policy=demo memory="$memory" recipe=memory memory_flavour=fast \
    compile_step=true '++encoder_overrides={state_token: joint}' steps="$steps" batch_size="$batch" balance=task \
    "++tasks=$tasks" seed=0 threads=1 recipe.write_source=noised out_dir="$out/$label" resume=false optim.lr="$lr"
"$python" recipes/evaluate.py "++policies={$label: [$out/$label/checkpoints/last]}" \
    'envs=[ButtonSequence-T1,ButtonSequence-T2,ButtonSequence-T3]' ++envs.ButtonSequence-T1.obs_mode=state \
    ++envs.ButtonSequence-T2.obs_mode=state ++envs.ButtonSequence-T3.obs_mode=state episodes=50 seed=100000 \
    processes=2 num_workers=0 'conditions=[full]' probe=false videos=0 threads=1 out_dir="$out/eval_$label"
