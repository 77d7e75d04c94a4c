#!/usr/bin/env bash
# One arm of the main job's recipe trained on the ButtonSequence distribution (T1-T3 held out) and evaluated on
# held-out T1-T3 and on the distribution, Full (and Reset each call for a memory arm), 50 episodes on the main
# job's seeds (docs/experiments/held_out_instructions.md). Eager steps (compile_step=false).
#   bash scripts/held_out_arm.sh ARM DEMOS OUT [train.py overrides...]
#   ARM: recast | matched_base | oracle (oracle: DEMOS must be the privileged store, evaluated in the privileged env)
#   bash scripts/held_out_arm.sh recast runs/held_out/demos runs/held_out/recast_gru '++encoder.text_encoder=gru'
#   PROGRAM_IN_STATE=false bash scripts/held_out_arm.sh ...   # a store collected without the program one-hot
set -euo pipefail
arm=${1:?recast, matched_base or oracle}; demos=${2:?demo store}; out=${3:?out dir}; shift 3
case $arm in
    recast) train=(memory=shared memory_flavour=fast recipe.write_source=noised); conditions=full,reset_each_call ;;
    matched_base|oracle) train=(memory=none); conditions=full ;;
    *) echo "unknown arm $arm" >&2; exit 2 ;;
esac
env=(++envs.ButtonSequence.obs_mode=state ++envs.ButtonSequence.chunk_execution=env
     ++held_out_envs.ButtonSequence-T1.obs_mode=state ++held_out_envs.ButtonSequence-T2.obs_mode=state
     ++held_out_envs.ButtonSequence-T3.obs_mode=state ++held_out_envs.ButtonSequence-T1.chunk_execution=env
     ++held_out_envs.ButtonSequence-T2.chunk_execution=env ++held_out_envs.ButtonSequence-T3.chunk_execution=env)
if [[ ${PROGRAM_IN_STATE:-true} == false ]]; then  # DEMOS collected with task_kwargs.program_in_state=false
    env+=(++envs.ButtonSequence.task_kwargs.program_in_state=false
          ++held_out_envs.ButtonSequence-T1.task_kwargs.program_in_state=false
          ++held_out_envs.ButtonSequence-T2.task_kwargs.program_in_state=false
          ++held_out_envs.ButtonSequence-T3.task_kwargs.program_in_state=false)
fi
if [[ $arm == oracle ]]; then
    env+=(++envs.ButtonSequence.privileged_progress=true ++held_out_envs.ButtonSequence-T1.privileged_progress=true
          ++held_out_envs.ButtonSequence-T2.privileged_progress=true ++held_out_envs.ButtonSequence-T3.privileged_progress=true)
fi
python recipes/train.py data="$demos" policy=demo recipe=memory "${train[@]}" compile_step=false \
    '++encoder.state_token=joint' steps=1500 batch_size=8 optim.lr=0.002 balance=task \
    '++tasks={ButtonSequence: sequence}' seed=0 threads=1 out_dir="$out/train" "$@"
python recipes/evaluate.py "++policies={$arm: [$out/train/checkpoints/last]}" 'envs=[ButtonSequence]' held_out=true \
    'envs@held_out_envs=[ButtonSequence-T1,ButtonSequence-T2,ButtonSequence-T3]' "${env[@]}" episodes=50 \
    seed=100000 processes=0 "conditions=[$conditions]" videos=0 threads=1 out_dir="$out/eval"
