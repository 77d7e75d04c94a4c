#!/usr/bin/env bash
# Issue 12, "fewer, larger batches": the main job's recast arm trained on the same number of windows in half the
# steps (1,250 x 16 instead of 2,500 x 8; everything else as recipes/demo.py passes it), then evaluated like the
# main job's plain evaluation (T1-T3, 50 episodes, seeds 100000-100049). Compare with the recast row of the same
# store's main job (docs/results.md, "Fewer, larger batches"); scripts/batch_cost.py measures the step costs.
#   bash scripts/larger_batches.sh DEMO_OUT_DIR [OUT_DIR]     # DEMO_OUT_DIR: a finished make demo's out_dir
set -euo pipefail
demo=${1:?the out_dir of a finished main job (its demos/ store is reused)}
out=${2:-runs/exp_larger_batches}
python=${PYTHON:-python}
tasks='{ButtonSequence-T1: sequence, ButtonSequence-T2: sequence, ButtonSequence-T3: sequence}'
"$python" recipes/train.py data="$demo/demos" policy=demo memory=shared recipe=memory memory_flavour=fast \
    compile_step=true '++encoder_overrides={state_token: joint}' steps=1250 batch_size=16 balance=task \
    "++tasks=$tasks" seed=0 threads=1 recipe.write_source=noised out_dir="$out/recast_b16" resume=false optim.lr=1e-3
"$python" recipes/evaluate.py "++policies={recast_b16: [$out/recast_b16/checkpoints/last]}" \
    'envs=[ButtonSequence-T1,ButtonSequence-T2,ButtonSequence-T3]' ++envs.ButtonSequence-T1.obs_mode=state \
    ++envs.ButtonSequence-T2.obs_mode=state ++envs.ButtonSequence-T3.obs_mode=state episodes=50 seed=100000 \
    processes=2 num_workers=0 'conditions=[full]' probe=false videos=0 threads=1 out_dir="$out/eval"
