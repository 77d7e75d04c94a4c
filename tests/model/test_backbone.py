"""Context encoders: shapes, padding masks, tokenizer determinism, input checks, the HF adapter."""

from __future__ import annotations

import copy
import zlib

import pytest
import torch

from recast_rl.model.backbone import (
    HFVisionLanguageEncoder,
    QwenVLImagePreprocessing,
    SmallEncoderConfig,
    SmallVisionLanguageEncoder,
    WordHashTokenizer,
)

SHORT = "Push the cube."
LONG = "pick up the red cube, then put it in the top drawer and close it"


def _images(cameras, batch, size, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {c: torch.randint(0, 256, (batch, 3, *size), dtype=torch.uint8, generator=g) for c in cameras}


def _rows(x, i):
    """Row i of every tensor (or camera) as a batch of one."""
    if isinstance(x, dict):
        return {k: v[i : i + 1] for k, v in x.items()}
    return None if x is None else x[i : i + 1]


@pytest.fixture(scope="module")
def small():
    torch.manual_seed(0)
    cfg = SmallEncoderConfig(
        token_dim=32, cameras=("base", "wrist"), image_size=(64, 48), stem_channels=(8, 16, 16),
        grid_size=2, proprio_dim=5, task_state_dim=3, vocab_size=512, max_instruction_len=24, text_heads=4,
    )  # fmt: skip
    return SmallVisionLanguageEncoder(cfg).eval()


def _small_inputs(enc, instructions, seed=0):
    b = len(instructions)
    g = torch.Generator().manual_seed(seed)
    ids, mask = enc.tokenize(instructions)
    return (
        _images(enc.cameras, b, enc.image_size, seed),
        torch.randn(b, enc.proprio_dim, generator=g),
        torch.randn(b, enc.task_state_dim, generator=g),
        ids,
        mask,
    )


# --- small encoder ------------------------------------------------------------------------------


def test_small_shapes_and_mask(small):
    images, proprio, task_state, ids, mask = _small_inputs(small, [SHORT, LONG])
    tokens, out_mask = small(images, proprio, task_state, ids, mask)
    n_fixed = 2 * 2**2 + 2  # two cameras x grid², proprio, task state
    assert ids.shape[1] == len(small.tokenizer.words(LONG)) + 1
    assert tokens.shape == (2, n_fixed + ids.shape[1], 32) == (2, small.num_tokens(ids.shape[1]), 32)
    assert out_mask.dtype == torch.bool and out_mask.shape == tokens.shape[:2]
    assert out_mask[:, :n_fixed].all()
    assert torch.equal(out_mask[:, n_fixed:], mask)
    assert not mask[0].all() and mask[1].all()  # the short instruction is padded
    assert tokens.isfinite().all()
    assert (tokens[~out_mask] == 0).all()
    # Each camera's own tokens respond to its image and not to the other camera's.
    other = dict(images, wrist=torch.zeros_like(images["wrist"]))
    tokens2, _ = small(other, proprio, task_state, ids, mask)
    assert torch.allclose(tokens2[:, :4], tokens[:, :4])
    assert not torch.allclose(tokens2[:, 4:8], tokens[:, 4:8])


@pytest.mark.parametrize("grad", [False, True], ids=["no_grad", "grad"])
def test_small_padding_does_not_change_valid_tokens(small, grad):
    images, proprio, task_state, ids, mask = _small_inputs(small, [SHORT, LONG])
    alone = small.tokenize([SHORT])
    assert alone[0].shape[1] < ids.shape[1]
    with torch.set_grad_enabled(grad):
        batched, batched_mask = small(images, proprio, task_state, ids, mask)
        single, single_mask = small(_rows(images, 0), proprio[:1], task_state[:1], *alone)
        # Garbage ids under the padding mask change nothing either.
        noisy = ids.masked_fill(~mask, 7)
        noisy_out, _ = small(images, proprio, task_state, noisy, mask)
    t = single.shape[1]
    assert torch.equal(batched_mask[0, :t], single_mask[0]) and not batched_mask[0, t:].any()
    torch.testing.assert_close(batched[0, :t], single[0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(noisy_out, batched, atol=1e-5, rtol=1e-5)


def test_small_gradients_reach_every_input_path(small):
    enc = copy.deepcopy(small).train()
    tokens, mask = enc(*_small_inputs(enc, [SHORT, LONG]))
    tokens[mask].square().mean().backward()
    for name in ("stem.convs.0.weight", "word_embed.weight", "proprio_token.net.0.weight",
                 "task_state_token.net.0.weight", "text.layers.0.self_attn.in_proj_weight"):  # fmt: skip
        grad = enc.get_parameter(name).grad
        assert grad is not None and grad.abs().sum() > 0, name


def test_tokenizer_is_deterministic_and_matches_its_definition():
    tok = WordHashTokenizer(vocab_size=1000, max_len=16)
    ids, mask = tok(["Pick up the CUBE!", "pick"])
    expected = [1] + [2 + zlib.crc32(w.encode()) % 998 for w in ("pick", "up", "the", "cube", "!")]
    assert ids[0].tolist() == expected
    assert ids[1].tolist() == expected[:2] + [0] * 4
    assert mask.tolist() == [[True] * 6, [True] * 2 + [False] * 4]
    again, _ = WordHashTokenizer(vocab_size=1000, max_len=16)(["pick up the cube !", "PICK"])
    assert torch.equal(again, ids)  # a fresh instance, other case and spacing: same ids
    assert tok([""])[0].tolist() == [[1]]  # an empty instruction still has its start token
    with pytest.raises(ValueError, match="max_instruction_len"):
        tok([" ".join(["word"] * 16)])
    with pytest.raises(ValueError, match="list of str"):
        tok("pick up the cube")


def test_tokenizer_fingerprint_guards_checkpoints(small):
    state = small.state_dict()
    assert "tokenizer.fingerprint" in state
    restored = SmallVisionLanguageEncoder(small.config).eval()
    restored.load_state_dict(state)
    inputs = _small_inputs(small, [SHORT, LONG])
    torch.testing.assert_close(restored(*inputs)[0], small(*inputs)[0])
    with pytest.raises(ValueError, match="fingerprint"):
        WordHashTokenizer(vocab_size=1000, max_len=8).load_state_dict(
            WordHashTokenizer(vocab_size=999, max_len=8).state_dict()
        )


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda a: a[0].pop("wrist"), r"images: expected cameras \['base', 'wrist'\].*missing \['wrist'\]"),
        (lambda a: a[0].update(side=a[0]["base"]), r"images: .*unexpected \['side'\]"),
        (
            lambda a: a[0].update(base=a[0]["base"][:, :, :32]),
            r"images\['base'\]: expected uint8 \[2, 3, 64, 48\]",
        ),
        (lambda a: a[0].update(base=a[0]["base"].float()), r"images\['base'\]: expected uint8.*got float32"),
        (lambda a: a[0].update(base=a[0]["base"].permute(0, 2, 3, 1)), r"images\['base'\]"),
        (lambda a: a.__setitem__(0, None), "images: expected cameras"),
        (lambda a: a.__setitem__(1, None), r"proprio: expected float \[B, 5\].*got None"),
        (lambda a: a.__setitem__(2, torch.randn(2, 4)), r"task_state: expected float \[2, 3\]"),
        (lambda a: a.__setitem__(3, a[3].int()), "instruction_tokens: expected an int64"),
        (lambda a: a.__setitem__(4, a[4][:, :2]), "instruction_mask: expected the shape"),
    ],
    ids=[
        "missing_camera",
        "extra_camera",
        "image_shape",
        "image_dtype",
        "channels_last",
        "no_images",
        "no_proprio",
        "task_state_dim",
        "token_dtype",
        "mask_shape",
    ],
)
def test_small_rejects_wrong_inputs(small, edit, field):
    args = list(_small_inputs(small, [SHORT, LONG]))
    edit(args)
    with pytest.raises(ValueError, match=field):
        small(*args)


def test_small_rejects_undeclared_inputs():
    enc = SmallVisionLanguageEncoder(SmallEncoderConfig(token_dim=16, cameras=(), text_heads=2))
    ids, mask = enc.tokenize([SHORT])
    tokens, out_mask = enc(None, None, None, ids, mask)
    assert tokens.shape == (1, ids.shape[1], 16) and out_mask.all()
    with pytest.raises(ValueError, match="proprio: this encoder was configured with proprio_dim=0"):
        enc(None, torch.zeros(1, 3), None, ids, mask)
    with pytest.raises(ValueError, match="images: this encoder declares no cameras"):
        enc(_images(["base"], 1, (64, 64)), None, None, ids, mask)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"token_dim": 0}, "token_dim"),
        ({"image_size": 16}, r"image_size: expected \(H, W\) with both >= 32"),
        ({"text_heads": 3}, "text_heads: expected a divisor of token_dim=128, got 3"),
        ({"cameras": ["a", "a"]}, "cameras"),
        ({"proprio_dim": -1}, "proprio_dim"),
        ({"vocab_size": 2}, "vocab_size"),
        ({"state_token": "concat"}, "state_token='concat' is invalid: expected one of"),
    ],
)
def test_small_config_rejects_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SmallEncoderConfig(**kwargs)


def test_joint_state_token_is_one_token_from_both_vectors():
    torch.manual_seed(0)
    kwargs = dict(token_dim=32, cameras=(), proprio_dim=5, task_state_dim=3, vocab_size=512, text_heads=4)
    separate = SmallVisionLanguageEncoder(SmallEncoderConfig(**kwargs)).eval()
    joint = SmallVisionLanguageEncoder(SmallEncoderConfig(**kwargs, state_token="joint")).eval()
    assert joint.proprio_token is None and joint.task_state_token is None
    ids, mask = joint.tokenize([SHORT, LONG])
    g = torch.Generator().manual_seed(1)
    proprio, task_state = torch.randn(2, 5, generator=g), torch.randn(2, 3, generator=g)
    tokens, out_mask = joint(None, proprio, task_state, ids, mask)
    assert tokens.shape[1] == joint.num_tokens(ids.shape[1]) == separate.num_tokens(ids.shape[1]) - 1
    assert out_mask[:, 0].all()
    # the one state token depends on both vectors; the text tokens on neither
    other, _ = joint(None, proprio, task_state + 1.0, ids, mask)
    assert not torch.allclose(other[:, 0], tokens[:, 0])
    torch.testing.assert_close(other[:, 1:], tokens[:, 1:])
    other, _ = joint(None, proprio + 1.0, task_state, ids, mask)
    assert not torch.allclose(other[:, 0], tokens[:, 0])


def test_small_config_is_plain_values():
    cfg = SmallEncoderConfig(cameras=["base"], image_size=[96, 128])  # as from YAML / JSON
    assert cfg.cameras == ("base",) and cfg.image_size == (96, 128)
    assert SmallEncoderConfig(**cfg.to_dict()) == cfg


# --- Hugging Face adapter on a tiny random Qwen3-VL -------------------------------------------------

IMAGE_TOKEN, VIDEO_TOKEN, VISION_START, VISION_END = 120, 121, 122, 123
WORDS = ["push", "pick", "up", "the", "red", "cube", "then", "put", "it", "in", "top", "drawer", "and", "close"]
WORDS += [",", ".", "!"]
SPECIAL = ("<|image_pad|>", "<|video_pad|>", "<|vision_start|>", "<|vision_end|>")


@pytest.fixture(scope="module")
def transformers():
    return pytest.importorskip("transformers", reason="the HF adapter needs the `vlm` extra (transformers)")


@pytest.fixture(scope="module")
def tiny_qwen(transformers):
    if not hasattr(transformers, "Qwen3VLModel"):
        pytest.skip(f"transformers {transformers.__version__} has no Qwen3VLModel (needs >= 4.57)")
    torch.manual_seed(0)
    config = transformers.Qwen3VLConfig(
        text_config=dict(
            vocab_size=128, hidden_size=32, intermediate_size=64, num_hidden_layers=3,
            num_attention_heads=2, num_key_value_heads=1, head_dim=16,
            rope_parameters=dict(rope_type="default", rope_theta=10000.0, mrope_section=[2, 3, 3],
                                 mrope_interleaved=True),
        ),
        vision_config=dict(
            depth=2, hidden_size=32, intermediate_size=64, num_heads=2, patch_size=8, spatial_merge_size=2,
            temporal_patch_size=2, out_hidden_size=32, num_position_embeddings=16,
            deepstack_visual_indexes=[0],
        ),
        image_token_id=IMAGE_TOKEN, video_token_id=VIDEO_TOKEN,
        vision_start_token_id=VISION_START, vision_end_token_id=VISION_END,
    )  # fmt: skip
    return transformers.Qwen3VLModel(config).eval()


@pytest.fixture(scope="module")
def tiny_tokenizer(transformers):
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers

    vocab = {w: i for i, w in enumerate(["[PAD]", "[UNK]", *WORDS])}
    vocab.update({tok: i for tok, i in zip(SPECIAL, (IMAGE_TOKEN, VIDEO_TOKEN, VISION_START, VISION_END), strict=True)})
    tok = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    return transformers.PreTrainedTokenizerFast(
        tokenizer_object=tok, pad_token="[PAD]", unk_token="[UNK]", additional_special_tokens=list(SPECIAL)
    )


@pytest.fixture(scope="module")
def tiny_checkpoint(transformers, tiny_qwen, tiny_tokenizer, tmp_path_factory):
    """A local folder holding the tiny model and a real Qwen3VLProcessor built around the tiny tokenizer."""
    kw = {"patch_size": 8, "temporal_patch_size": 2, "merge_size": 2}
    image_processor = transformers.Qwen2VLImageProcessor(
        **kw, image_mean=[0.5] * 3, image_std=[0.5] * 3, size={"shortest_edge": 32 * 32, "longest_edge": 64 * 64}
    )
    processor = transformers.Qwen3VLProcessor(
        image_processor=image_processor,
        tokenizer=tiny_tokenizer,
        video_processor=transformers.Qwen3VLVideoProcessor(**kw),
    )
    path = tmp_path_factory.mktemp("tiny_qwen3_vl")
    tiny_qwen.save_pretrained(path)
    processor.save_pretrained(path)
    return path, processor


def _tiny_pre():
    return QwenVLImagePreprocessing(patch_size=8, min_pixels=32 * 32, max_pixels=64 * 64)


def _hf(model, tokenizer, **kwargs):
    torch.manual_seed(1)
    kwargs = {"token_dim": 24, "cameras": ("base", "wrist"), "image_size": 32, "proprio_dim": 4, **kwargs}
    return HFVisionLanguageEncoder(copy.deepcopy(model), preprocessing=_tiny_pre(), tokenizer=tokenizer, **kwargs)


def _hf_inputs(enc, instructions, seed=0):
    ids, mask = enc.tokenize(instructions)
    g = torch.Generator().manual_seed(seed)
    proprio = torch.randn(len(instructions), 4, generator=g)
    return _images(enc.cameras, len(instructions), enc.image_size, seed), proprio, None, ids, mask


def test_hf_adapter_shapes_and_mask(tiny_qwen, tiny_tokenizer):
    enc = _hf(tiny_qwen, tiny_tokenizer)
    images, proprio, _, ids, mask = _hf_inputs(enc, [SHORT, LONG])
    assert mask[1].all() and not mask[0].all()
    assert ids[0, 0].item() == WORDS.index("push") + 2  # the injected tokenizer's ids, right-padded
    with torch.no_grad():
        tokens, out_mask = enc(images, proprio, None, ids, mask)
    n_fixed = 2 * (4 + 2) + 1  # per camera: <vs> + (32/8)² / 2² image tokens + <ve>; one proprio token
    assert tokens.shape == (2, n_fixed + ids.shape[1], 24) == (2, enc.num_tokens(ids.shape[1]), 24)
    assert out_mask.shape == (2, tokens.shape[1]) and out_mask.dtype == torch.bool
    assert out_mask[:, :n_fixed].all() and torch.equal(out_mask[:, n_fixed:], mask)
    assert tokens.isfinite().all() and (tokens[~out_mask] == 0).all()


def test_hf_adapter_padding_does_not_change_valid_tokens(tiny_qwen, tiny_tokenizer):
    enc = _hf(tiny_qwen, tiny_tokenizer)
    images, proprio, _, ids, mask = _hf_inputs(enc, [SHORT, LONG])
    with torch.no_grad():
        batched, _ = enc(images, proprio, None, ids, mask)
        single, single_mask = enc(_rows(images, 0), proprio[:1], None, *enc.tokenize([SHORT]))
    t = single.shape[1]
    assert single_mask.all()
    torch.testing.assert_close(batched[0, :t], single[0], atol=1e-5, rtol=1e-4)


def test_hf_adapter_dropping_later_layers_keeps_the_chosen_layer(tiny_qwen, tiny_tokenizer):
    full = _hf(tiny_qwen, tiny_tokenizer, layer=2, drop_unused_layers=False)
    cut = _hf(tiny_qwen, tiny_tokenizer, layer=2, drop_unused_layers=True)
    assert len(full.vlm.language_model.layers) == 3 and len(cut.vlm.language_model.layers) == 2
    inputs = _hf_inputs(full, [SHORT, LONG])
    with torch.no_grad():
        torch.testing.assert_close(cut(*inputs)[0], full(*inputs)[0], atol=1e-5, rtol=1e-4)
        last = _hf(tiny_qwen, tiny_tokenizer, layer=-1)(*inputs)[0]
    assert not torch.allclose(last, full(*inputs)[0])  # the layer choice is honoured


@pytest.mark.parametrize("freeze", [True, False])
def test_hf_adapter_freezing(tiny_qwen, tiny_tokenizer, freeze):
    enc = _hf(tiny_qwen, tiny_tokenizer, freeze=freeze).train()
    assert enc.vlm.training is not freeze and enc.proj.training
    tokens, mask = enc(*_hf_inputs(enc, [SHORT, LONG]))
    tokens[mask].square().mean().backward()
    vlm_grads = [p.grad for p in enc.vlm.parameters()]
    assert all(g is None for g in vlm_grads) is freeze
    assert enc.proj[1].weight.grad.abs().sum() > 0 and enc.proprio_token.net[0].weight.grad is not None


@pytest.mark.parametrize("size", [(32, 32), (48, 32), (30, 34)], ids=["square", "tall", "resized"])
def test_hf_preprocessing_matches_the_image_processor(transformers, size):
    processor = transformers.Qwen2VLImageProcessor(
        patch_size=8, temporal_patch_size=2, merge_size=2, image_mean=[0.5] * 3, image_std=[0.5] * 3,
        size={"shortest_edge": 32 * 32, "longest_edge": 64 * 64},
    )  # fmt: skip
    pre = QwenVLImagePreprocessing.from_image_processor(processor)
    assert pre == _tiny_pre()
    images = _images(["x"], 2, size)["x"]
    ref = processor(images=list(images), return_tensors="pt")
    assert ref["image_grid_thw"].tolist() == [list(pre.grid(*size))] * 2
    torch.testing.assert_close(pre(images).flatten(0, 1), ref["pixel_values"], atol=1e-6, rtol=0)


def test_hf_adapter_errors(tiny_qwen, tiny_tokenizer):
    enc = _hf(tiny_qwen, None)
    with pytest.raises(ValueError, match="tokenizer: this encoder has none"):
        enc.tokenize([SHORT])
    enc = _hf(tiny_qwen, tiny_tokenizer)
    images, proprio, _, ids, mask = _hf_inputs(enc, [SHORT])
    with pytest.raises(ValueError, match=r"images\['wrist'\]: expected uint8 \[1, 3, 32, 32\]"):
        enc(dict(images, wrist=images["wrist"][..., :16]), proprio, None, ids, mask)
    with pytest.raises(ValueError, match="layer: expected in"):
        _hf(tiny_qwen, tiny_tokenizer, layer=7)
    with pytest.raises(ValueError, match="model: expected a Qwen-VL model"):
        HFVisionLanguageEncoder(torch.nn.Linear(2, 2), token_dim=8, cameras=("base",), image_size=32)


def test_hf_from_pretrained_matches_the_processor_pipeline(transformers, tiny_checkpoint):
    """Loaded from a local folder, the adapter gives the hidden states the model gives on the processor's inputs."""
    path, processor = tiny_checkpoint
    enc = HFVisionLanguageEncoder.from_pretrained(
        str(path), token_dim=24, cameras=("base",), image_size=32, local_files_only=True, layer=2
    ).eval()
    assert enc.preprocessing == _tiny_pre() and len(enc.vlm.language_model.layers) == 2
    images = _images(["base"], 1, (32, 32))
    ids, mask = enc.tokenize([SHORT])
    ref_inputs = processor(
        text=[f"<|vision_start|><|image_pad|><|vision_end|>{SHORT}"], images=list(images["base"]), return_tensors="pt"
    )
    reference = transformers.Qwen3VLModel.from_pretrained(str(path), local_files_only=True).eval()
    with torch.no_grad():
        tokens, out_mask = enc(images, None, None, ids, mask)
        hidden = reference(**ref_inputs, output_hidden_states=True, use_cache=False).hidden_states[2]
        expected = enc.proj(hidden)
    assert out_mask.all() and tokens.shape == expected.shape
    torch.testing.assert_close(tokens, expected, atol=1e-5, rtol=1e-4)
