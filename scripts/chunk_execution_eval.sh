#!/usr/bin/env bash
# The main job's evaluations with the chunk run by the transforms and inside the env (EnvConfig
# chunk_execution), on a finished job's demos and trained arms: both out_dirs copy its demo stores and its runs/
# (train.py finds every arm finished and skips it), so only the evaluation stages run. The two jobs run at
# the same time, one stage at a time each (parallel_jobs=1), so each holds one of the two cores and both meet the
# same machine (this machine's speed moves by up to 1.5x between hours). Then every episode record of the two is
# compared (the checkpoint path aside) and each job's stage table is printed (docs/envs.md, "the chunk inside the
# env").
#   bash scripts/chunk_execution_eval.sh runs/demo [OUT_PREFIX]     # -> OUT_PREFIX_transform, OUT_PREFIX_env
set -euo pipefail
demo=${1:?the out_dir of a finished main job}
prefix=${2:-runs/demo_chunks}
pids=()
for execution in transform env; do
    out=${prefix}_${execution}
    rm -rf "$out" && mkdir -p "$out/runs"
    # copies, not links: each job's collect stage opens its stores for writing (an exclusive lock)
    cp -r "$demo/demos" "$demo/demos_privileged" "$out/"
    cp -r "$demo/runs/." "$out/runs/"
    python recipes/demo.py out_dir="$out" "++env_overrides.chunk_execution=$execution" parallel_jobs=1 \
        > "$out.log" 2>&1 &
    pids+=($!)
done
for pid in "${pids[@]}"; do wait "$pid"; done
python - "${prefix}_transform" "${prefix}_env" <<'PY'
import json, sys
from pathlib import Path
a, b = map(Path, sys.argv[1:])
same = compared = 0
for path in sorted((a / "evaluations").rglob("episodes.json")):
    left, right = (json.loads(p.read_text()) for p in (path, b / path.relative_to(a)))
    for record in (*left, *right):
        record.pop("checkpoint")
    compared += len(left)
    same += sum(x == y for x, y in zip(left, right, strict=True))
print(f"{same} of {compared} episode records the same")
for out in (a, b):
    print(f"\n{out}:\n" + "\n".join(l for l in (out / "summary.md").read_text().splitlines() if "evaluate" in l or "sum of" in l))
PY
