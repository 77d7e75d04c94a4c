"""Configs: presets, overrides and the errors bad values raise."""

import dataclasses

import pytest

from recast_rl.config import ExpertConfig, MemoryConfig, PolicyConfig, preset


def test_paper_preset_matches_the_paper():
    cfg = preset("paper")
    e, m = cfg.expert, cfg.memory
    assert (e.num_blocks, e.width, e.num_heads, e.num_slots) == (16, 768, 12, 32)
    assert (e.chunk_size, cfg.num_flow_steps) == (8, 4)
    assert (m.num_sites, m.memory_dim, m.memory_hidden, m.base_lr) == (8, 256, 512, 0.1)


def test_small_preset_is_the_cpu_default():
    cfg = preset("small")
    assert (cfg.expert.width, cfg.expert.num_blocks, cfg.memory.num_sites, cfg.expert.num_slots) == (128, 4, 2, 16)
    assert (cfg.memory.memory_dim, cfg.memory.memory_hidden, cfg.expert.num_heads) == (64, 128, 4)


def test_overrides_reach_both_halves_and_keep_them_consistent():
    cfg = preset("tiny", memory_kind="layer_local", width=48, num_blocks=6, action_dim=7, num_flow_steps=2)
    assert cfg.expert.width == cfg.memory.width == 48
    assert cfg.expert.num_sites == cfg.memory.num_sites == 3
    assert cfg.expert.action_dim == 7 and cfg.num_flow_steps == 2 and cfg.memory_kind == "layer_local"


def test_the_memory_sizes_are_derived_from_the_expert():
    """One source: ``memory.width`` / ``num_sites`` come from ``expert.width`` / ``num_blocks // 2``; a
    config that states them (a checkpoint saved before) must agree, or is refused naming the field."""
    cfg = PolicyConfig(expert=ExpertConfig(width=64, num_blocks=6, num_heads=4), memory=MemoryConfig(memory_dim=8))
    assert (cfg.memory.width, cfg.memory.num_sites) == (64, 3)
    saved = cfg.to_dict()
    assert saved["memory"]["width"] == 64 and PolicyConfig.from_dict(saved) == cfg  # stated and agreeing
    standalone = MemoryConfig(memory_dim=8)
    PolicyConfig(memory=standalone)
    assert standalone.width is None  # the argument is not changed
    with pytest.raises(ValueError, match=r"memory.num_sites=3 is invalid: expected expert.num_blocks / 2 = 2"):
        preset("tiny", num_sites=3)
    tiny = preset("tiny").to_dict()
    with pytest.raises(ValueError, match=r"memory.num_sites=3 is invalid: expected expert.num_blocks / 2 = 2"):
        PolicyConfig.from_dict({**tiny, "memory": {**tiny["memory"], "num_sites": 3}})  # a saved config, edited


def test_round_trip_through_a_dict():
    cfg = preset("small", action_dim=5)
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(("build", "match"), [
    (lambda: preset("huge"), r"preset='huge'.*paper"),
    (lambda: preset("tiny", widht=3), r"override widht=3 is unknown"),
    (lambda: preset("tiny", memory_kind="lstm"), r"memory_kind='lstm'.*shared"),
    (lambda: preset("tiny", num_blocks=5), r"expert.num_blocks=5.*even"),
    (lambda: preset("tiny", num_heads=5), r"expert.width=32.*num_heads=5"),
    (lambda: preset("tiny", memory_dim=0), r"memory.memory_dim=0.*positive integer"),
    (lambda: preset("tiny", num_flow_steps=0), r"num_flow_steps=0"),
    (lambda: MemoryConfig(on_divergence="ignore"), r"on_divergence='ignore'.*raise"),
    (lambda: ExpertConfig(chunk_size=2.5), r"expert.chunk_size=2.5"),
    (lambda: PolicyConfig(memory=dataclasses.replace(MemoryConfig(), width=64)), r"memory.width=64.*expert.width=128"),
])
def test_bad_values_name_the_field_and_value(build, match):
    with pytest.raises(ValueError, match=match):
        build()
