#!/usr/bin/env bash
# One of the main job's memory arms (`recast` or `layer_local`) alone on a given store, steps and training seed: its
# train.py stage (the overrides demo.py passes for the arm in recipes/configs/demo.yaml and the budget's lr) and its
# evaluation stage (held-out T1-T3 and the distribution, Full and Reset each call, 50 episodes on the job's seeds),
# the commands `make demo` prints for the arm (docs/experiments/held_out_instructions.md, "More demos per program").
#   bash scripts/main_job_memory_arm.sh ARM STORE STEPS SEED OUT [train.py overrides...]
#   bash scripts/main_job_memory_arm.sh recast runs/demo/demos/held_out 4500 1 runs/exp/recast_seed1
set -euo pipefail
arm=${1:?recast or layer_local}; store=${2:?demo store}; steps=${3:?optimiser steps}; seed=${4:?training seed}
out=${5:?out dir}; shift 5
case $arm in
    recast) memory=shared ;;
    layer_local) memory=layer_local ;;
    *) echo "ARM=$arm: expected recast or layer_local (the main job's memory arms)" >&2; exit 2 ;;
esac
python recipes/train.py data="$store" policy=demo memory="$memory" recipe=memory memory_flavour=fast compile_step=true \
    '++encoder={type: small, state_token: joint, text_encoder: gru}' batch_size=8 balance=task \
    '++tasks={ButtonSequence: sequence}' threads=1 recipe.write_source=noised recipe.next_press_weight=0.5 \
    optim.lr=0.002 progress=false steps="$steps" seed="$seed" out_dir="$out/train" "$@"
env=(++envs.ButtonSequence.obs_mode=state ++envs.ButtonSequence.chunk_execution=env
     ++envs.ButtonSequence.task_kwargs.program_in_state=false)
for task in ButtonSequence-T1 ButtonSequence-T2 ButtonSequence-T3; do
    env+=("++held_out_envs.$task.obs_mode=state" "++held_out_envs.$task.chunk_execution=env"
          "++held_out_envs.$task.task_kwargs.program_in_state=false")
done
python recipes/evaluate.py "++policies={$arm: [$out/train/checkpoints/last]}" 'envs=[ButtonSequence]' held_out=true \
    'envs@held_out_envs=[ButtonSequence-T1,ButtonSequence-T2,ButtonSequence-T3]' "${env[@]}" episodes=50 \
    seed=100000 processes=0 num_workers=0 'conditions=[full,reset_each_call]' probe=false videos=0 threads=1 \
    out_dir="$out/eval"
