"""The Hugging Face encoder as a policy's encoder, on a tiny random Qwen3-VL saved with ``save_pretrained``: what
each ``train`` mode trains, checkpoints and ``save_pretrained`` round trips (the same actions after loading), the
frozen backbone referenced by path and checksum, and the refusals of bad inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from recast_rl import keys
from recast_rl.checkpoint import CheckpointError, load_policy, read_checkpoint_metadata, save_checkpoint
from recast_rl.model.backbone import HFEncoderConfig
from recast_rl.model.backbone.factory import check_encoder_choice
from recast_rl.model.backbone.hf_config import backbone_entries, is_hub_id, resolve_backbone
from recast_rl.policy import RecastPolicy

pytest.importorskip("transformers", reason="the HF encoder needs the `vlm` extra")
INSTRUCTIONS = ["press orange once, then blue twice", "press blue three times"]
CAMERAS = ("base_camera",)


@pytest.fixture(scope="module")
def qwen_dir(tmp_path_factory) -> Path:
    from recast_rl.model.backbone.tiny_qwen import instruction_words, save_tiny_qwen3_vl

    return save_tiny_qwen3_vl(tmp_path_factory.mktemp("qwen") / "tiny", instruction_words(INSTRUCTIONS))


def _policy(qwen_dir: Path, train: str = "none", **fields) -> RecastPolicy:
    torch.manual_seed(0)
    return RecastPolicy.from_preset("tiny", action_dim=4, proprio_dim=6, cameras=CAMERAS, image_size=(64, 64),
                                    encoder={"type": "hf", "name_or_path": str(qwen_dir), "train": train, **fields})


def _obs(seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {keys.PROPRIO: torch.randn(6, generator=g), keys.INSTRUCTION: INSTRUCTIONS[0],
            keys.IMAGES: {"base_camera": torch.randint(0, 256, (3, 64, 64), dtype=torch.uint8, generator=g)}}


def _act(policy: RecastPolicy, obs: dict) -> torch.Tensor:
    policy.eval()
    policy.noise_generator = torch.Generator().manual_seed(3)
    with torch.no_grad():
        return policy.act(obs)


def _trainable(module: torch.nn.Module) -> set[str]:
    return {name for name, p in module.named_parameters() if p.requires_grad}


def test_each_train_mode_trains_what_it_names(qwen_dir):
    frozen, full, lora = (_policy(qwen_dir, mode) for mode in ("none", "all", "lora"))
    assert not _trainable(frozen.encoder.vlm)
    assert _trainable(full.encoder.vlm) == {name for name, _ in full.encoder.vlm.named_parameters()}
    adapters = _trainable(lora.encoder.vlm)
    assert adapters and all("lora_" in name for name in adapters)
    for policy in (frozen, full, lora):  # the projection into the expert's width always trains
        assert {"proj.1.weight", "proj.1.bias"} <= _trainable(policy.encoder)


def test_a_gradient_reaches_the_backbone_only_where_it_trains(qwen_dir):
    obs = _obs()
    for mode in ("none", "all", "lora"):
        policy = _policy(qwen_dir, mode).train()
        ids, mask = policy.encoder.tokenize([obs[keys.INSTRUCTION]])
        images = {c: v[None] for c, v in obs[keys.IMAGES].items()}
        tokens, _ = policy.encoder(images, torch.zeros(1, 6), None, ids, mask)
        tokens.square().sum().backward()
        grads = {n for n, p in policy.encoder.vlm.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0}
        assert grads == {n for n in _trainable(policy.encoder.vlm) if n in grads} and bool(grads) == (mode != "none")


@pytest.mark.parametrize("mode", ["none", "all", "lora"])
def test_a_checkpoint_and_save_pretrained_give_back_the_same_policy(qwen_dir, tmp_path, mode):
    policy = _policy(qwen_dir, mode)
    with torch.no_grad():  # moved off its initialisation, so a rebuilt-but-not-loaded policy would differ
        for p in policy.parameters():
            if p.requires_grad:
                p.add_(0.01 * torch.randn_like(p))
    expected = _act(policy, _obs())
    save_checkpoint(tmp_path / "ckpt", policy=policy, step=3)
    policy.save_pretrained(tmp_path / "shared")
    assert sorted(p.name for p in (tmp_path / "shared").iterdir()) == ["backbone", "config.json", "model.safetensors"]
    for loaded in (load_policy(tmp_path / "ckpt", use_ema=False), RecastPolicy.from_pretrained(tmp_path / "shared")):
        assert torch.equal(_act(loaded, _obs()), expected)
        assert _trainable(loaded.encoder.vlm) == _trainable(policy.encoder.vlm)
    meta = read_checkpoint_metadata(tmp_path / "ckpt")
    reference = meta["encoder"]["backbone"]
    assert (reference is None) == (mode == "all")
    if reference is not None:  # the frozen weights are referenced, not copied
        assert reference["name_or_path"] == str(qwen_dir.resolve()) and reference["entries"] == len(
            backbone_entries(policy.encoder))
    from safetensors.torch import load_file

    held = {k for k in load_file(tmp_path / "ckpt" / "policy.safetensors") if k.startswith("encoder.vlm.")}
    assert (len(held) > 0) == (mode != "none")
    assert all("lora_" in k for k in held) or mode == "all"


def test_the_small_encoder_round_trips_through_save_pretrained(tmp_path):
    torch.manual_seed(0)
    policy = RecastPolicy.from_preset("tiny", action_dim=4, proprio_dim=6, encoder={"text_encoder": "gru"})
    obs = {keys.PROPRIO: torch.randn(6), keys.INSTRUCTION: INSTRUCTIONS[1]}
    expected = _act(policy, obs)
    loaded = RecastPolicy.from_pretrained(policy.save_pretrained(tmp_path / "small"))
    assert loaded.encoder.config.text_encoder == "gru" and torch.equal(_act(loaded, obs), expected)


def test_a_referenced_backbone_that_is_missing_or_differs_is_refused(qwen_dir, tmp_path):
    from recast_rl.model.backbone.tiny_qwen import instruction_words, save_tiny_qwen3_vl

    copy = tmp_path / "copy"
    shutil.copytree(qwen_dir, copy)
    save_checkpoint(tmp_path / "ckpt", policy=_policy(copy), step=1)
    save_tiny_qwen3_vl(copy, instruction_words(INSTRUCTIONS), seed=1)  # same architecture, other weights
    with pytest.raises(CheckpointError, match="differs from the one the checkpoint was trained with"):
        load_policy(tmp_path / "ckpt", use_ema=False)
    shutil.rmtree(copy)
    with pytest.raises(CheckpointError, match=r"references its frozen backbone at .*copy.*cannot be read"):
        load_policy(tmp_path / "ckpt", use_ema=False)


def test_a_damaged_backbone_file_is_refused(qwen_dir, tmp_path):
    save_checkpoint(tmp_path / "ckpt", policy=_policy(qwen_dir, "all"), step=1)
    config = tmp_path / "ckpt" / "backbone" / "config.json"
    config.write_text(config.read_text().replace('"hidden_size": 32', '"hidden_size": 64', 1))
    with pytest.raises(CheckpointError, match=r"backbone/config.json is damaged"):
        load_policy(tmp_path / "ckpt", use_ema=False)


def test_bad_backbone_paths_and_fields_are_refused_naming_them(qwen_dir, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    other = tmp_path / "bert"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"model_type": "bert"}))
    cases = [
        ({"name_or_path": str(tmp_path / "missing")}, "no such directory"),
        ({"name_or_path": str(empty)}, "config.json is missing; expected a Qwen-VL checkpoint directory"),
        ({"name_or_path": str(other)}, "model_type='bert'; expected a Qwen-VL checkpoint"),
        ({"name_or_path": str(qwen_dir), "dtype": "float16"}, "encoder.dtype='float16' is invalid"),
        ({"name_or_path": str(qwen_dir), "train": "half"}, "encoder.train='half' is invalid"),
        ({"name_or_path": str(qwen_dir), "lora_rank": 0}, "encoder.lora_rank=0 is invalid"),
        ({"name_or_path": str(qwen_dir), "depth": 3}, "fields of the hf encoder"),
    ]
    for fields, message in cases:
        with pytest.raises(ValueError, match=message):
            check_encoder_choice({"type": "hf", **fields})
    with pytest.raises(ValueError, match=r"encoder.image_size=\[32, 32\] is invalid: expected the data's image size"):
        _policy(qwen_dir, image_size=[32, 32])
    with pytest.raises(ValueError, match="at least one camera"):
        RecastPolicy.from_preset("tiny", action_dim=4, encoder={"type": "hf", "name_or_path": str(qwen_dir)})


def test_images_of_another_size_than_the_configured_one_are_refused(qwen_dir):
    policy = _policy(qwen_dir)
    obs = _obs()
    obs[keys.IMAGES] = {"base_camera": torch.zeros(3, 32, 32, dtype=torch.uint8)}
    with pytest.raises(ValueError, match="base_camera"):
        policy.act(obs)


def test_only_a_hub_id_that_is_not_a_local_directory_goes_to_the_hub(qwen_dir):
    assert resolve_backbone(str(qwen_dir)) == (str(qwen_dir), True)
    assert is_hub_id("Qwen/Qwen3-VL-4B-Instruct") and resolve_backbone("Qwen/Qwen3-VL-4B-Instruct")[1] is False
    for path in ("./models/qwen", "/models/qwen", "~/qwen", "a/b/c", "qwen"):
        assert not is_hub_id(path)


def test_hf_config_records_plain_values():
    config = HFEncoderConfig(name_or_path="Qwen/Qwen3-VL-4B-Instruct", cameras=["a"], image_size=[64, 64])
    assert config.to_dict()["cameras"] == ["a"] and config.referenced
    assert not HFEncoderConfig(name_or_path="x/y", train="all").referenced


def test_bfloat16_is_refused_on_a_gpu_without_it(monkeypatch):
    from recast_rl.model.backbone.hf_config import check_dtype_on_device

    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: False)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device=None: "an old GPU")
    with pytest.raises(ValueError, match=r"encoder.dtype='bfloat16' is invalid on cuda:0 \(an old GPU\)"):
        check_dtype_on_device("bfloat16", torch.device("cuda", 0))
    check_dtype_on_device("float32", torch.device("cuda", 0))
    check_dtype_on_device("bfloat16", torch.device("cpu"))


def test_a_size_the_data_sets_must_agree_with_it(qwen_dir):
    with pytest.raises(ValueError, match=r"encoder.proprio_dim=3 is invalid: expected 6 \(the data's proprio width\)"):
        _policy(qwen_dir, proprio_dim=3)
    assert _policy(qwen_dir, proprio_dim=6).encoder.proprio_dim == 6
