#!/usr/bin/env bash
# One motor-skill experiment (docs/results.md, "Main job preset: `demo`"): train one
# decision-recipe arm on a demo store, then evaluate it on the main job's 50 seeds per task.
#
#   scripts/motor_skill_run.sh NAME STORE PRIVILEGED [train.py overrides ...]
#
# NAME: the run's folder under runs/exp12/; STORE: a demo store of ButtonSequence-T1..T3 (state
# observations); PRIVILEGED: true (the oracle: store and env with privileged_progress) or false. The
# defaults are the main job's oracle / Matched Base arm (tiny, 3,500 x 32, Adam 1e-3, joint state token);
# ARM replaces the arm's recipe part (default: the decision recipe), extra arguments add train.py overrides,
# CONDITIONS the evaluated conditions (default [full]). One thread for training, evaluation in PROCESSES
# (default 1) processes. A memory arm, for example:
#   ARM="memory=shared recipe=memory memory_flavour=fast steps=1500 batch_size=8" \
#       CONDITIONS="[full,reset_each_call]" scripts/motor_skill_run.sh recast STORE false
set -euo pipefail
name=$1; store=$2; privileged=$3; shift 3
out=runs/exp12/$name
tasks='++tasks={ButtonSequence-T1: sequence, ButtonSequence-T2: sequence, ButtonSequence-T3: sequence}'
arm=${ARM:-memory=none recipe=decision steps=3500 batch_size=32}
# shellcheck disable=SC2086  # $arm is a list of overrides
python recipes/train.py data="$store" policy=tiny $arm balance=task \
    "$tasks" optim.lr=1e-3 '++encoder.state_token=joint' seed=0 threads=1 out_dir="$out" "$@"
envs=()
for t in T1 T2 T3; do
    envs+=("++envs.ButtonSequence-$t.obs_mode=state" "++envs.ButtonSequence-$t.privileged_progress=$privileged")
done
python recipes/evaluate.py "++policies={$name: [$out/checkpoints/last]}" \
    'envs=[ButtonSequence-T1,ButtonSequence-T2,ButtonSequence-T3]' "${envs[@]}" episodes=50 seed=100000 videos=0 \
    processes="${PROCESSES:-1}" conditions="${CONDITIONS:-[full]}" out_dir="$out/eval"
