# A Hugging Face Qwen-VL backbone (the paper: Qwen3-VL-4B-Instruct) on camera images: HFEncoderConfig fields
# (docs/backbone.md). Needs the `vlm` extra and a store collected with obs_mode=rgb.
#   python recipes/train.py ... encoder=hf encoder.name_or_path=/models/Qwen3-VL-4B-Instruct encoder.train=all
type: hf
name_or_path: ???            # a local checkpoint directory (offline), or a hub id owner/name (downloads)
dtype: float32               # float32 | bfloat16 (the backbone's weights; the action expert stays float32)
train: none                  # none: frozen, checkpoints reference it by path + sha256 | all: full fine-tuning (the
                             #   paper), its weights go into checkpoints | lora: low-rank adapters (peft) on the
                             #   language model's attention, the base frozen and referenced
lora_rank: 8                 # r of the adapters (train=lora)
gradient_checkpointing: false   # recompute the backbone's activations in backward (train=all or lora)
layer: -1                    # the language model's hidden state fed to the policy (-1: the last)
prompt: "{instruction}"      # applied to the instruction before tokenising
max_instruction_len: 64      # most instruction tokens (a longer instruction is refused)
cameras: []                  # camera names in token order; []: the store's, sorted
image_size: []               # [H, W]; []: the store's (another size is refused)
