"""``benchmarks/gpu_check.py`` in its CPU fallback: one table with every part, each with a number or an explicit
``skipped: no CUDA``, written as markdown and JSON, exit code 0; and the builder of the 4B-dimension backbone,
run here on the tiny config."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "gpu_check.py"
#: every part of the table, by its check column's prefix
PARTS = ("training step", "collector (GPU sim)", "collector (CPU sim)", "policy call (tiny Qwen3-VL)",
         "policy call (Qwen3-VL-4B dims)", "torchrun")


def _has_number(text: str) -> bool:
    return any(ch.isdigit() for ch in text)


@pytest.mark.slow
def test_the_cpu_fallback_prints_one_table_with_every_part_and_exits_0(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CUDA_VISIBLE_DEVICES": ""}
    done = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    table = [line for line in done.stdout.splitlines() if line.startswith("| ")][1:]  # without the header row
    assert (tmp_path / "gpu_check.md").read_text() == done.stdout
    assert "no CUDA" in done.stdout.splitlines()[0] and "63.9 ms" in done.stdout
    record = json.loads((tmp_path / "gpu_check.json").read_text())
    rows = record["rows"]
    assert record["device"] == "cpu" and len(rows) == len(table)
    for name in PARTS:
        mine = [r for r in rows if r["check"] == name]
        assert mine, f"no {name!r} row in {[r['check'] for r in rows]}"
        for r in mine:
            assert r["status"] in ("ok", "skipped"), r
            if r["status"] == "ok":
                assert r["values"] and _has_number(r["result"]), r
            else:
                assert r["result"].startswith("skipped: no CUDA"), r
    by_check = {(r["check"], r["setting"]): r for r in rows}
    assert all(r["status"] == "skipped" for (check, _), r in by_check.items()
               if check in ("collector (GPU sim)", "policy call (Qwen3-VL-4B dims)"))
    eager = [r for r in rows if r["check"] == "policy call (tiny Qwen3-VL)" and r["status"] == "ok"]
    assert sorted(r["values"]["batch"] for r in eager) == [1, 8]
    assert all(r["values"]["ratio"] == pytest.approx(r["values"]["shared_ms"] / r["values"]["none_ms"]) for r in eager)
    (train,) = [r for r in rows if r["check"] == "training step"]
    assert train["values"]["ms_per_step"] > 0
    (run,) = [r for r in rows if r["check"] == "torchrun"]
    assert run["values"]["backend"] == "gloo" and run["values"]["checkpoint"]


def test_the_paper_size_builder_makes_a_frozen_bf16_encoder_a_policy_calls(tmp_path):
    """The 4B-dimension path (CUDA only in the script) on the tiny config: built on the device, bfloat16, frozen,
    with an image processor matching its vision tower; one eager call of each memory."""
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        import gpu_check
    finally:
        sys.path.remove(str(SCRIPT.parent))
    transformers = pytest.importorskip("transformers")
    from recast_rl.config import preset
    from recast_rl.model.backbone.tiny_qwen import instruction_words, save_tiny_qwen3_vl, tiny_qwen3_vl_config
    from recast_rl.policy import RecastPolicy

    qwen = save_tiny_qwen3_vl(tmp_path / "qwen", instruction_words([gpu_check.INSTRUCTION]))
    tokenizer = transformers.AutoProcessor.from_pretrained(str(qwen), local_files_only=True).tokenizer
    config = preset("tiny", memory_kind="shared", action_dim=gpu_check.ACTION_DIM)
    encoder = gpu_check.paper_size_encoder(tiny_qwen3_vl_config(), tokenizer, device=torch.device("cpu"),
                                           token_dim=config.expert.context_dim, proprio_dim=gpu_check.PROPRIO_DIM,
                                           task_state_dim=gpu_check.TASK_STATE_DIM, image_pixels=(32 * 32, 128 * 128))
    assert {p.dtype for p in encoder.vlm.parameters()} == {torch.bfloat16}
    assert not any(p.requires_grad for p in encoder.vlm.parameters())
    assert encoder.preprocessing.patch_size == tiny_qwen3_vl_config().vision_config.patch_size
    for memory in gpu_check.MEMORIES:
        policy = RecastPolicy(preset("tiny", memory_kind=memory, action_dim=gpu_check.ACTION_DIM), encoder).eval()
        assert encoder.num_tokens(8) <= gpu_check.CONTEXT_TOKENS
        gpu_check.make_call(policy, 2, None, compiled=False)()
