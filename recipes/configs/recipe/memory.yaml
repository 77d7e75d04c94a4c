# The memory recipe: windows from the episode start, frames one policy call apart (stride H), up to T=16,
# the memory written from the policy's own K-step generation (as at deployment), R=2.
name: memory
window: 16
stride: null           # null: H (the policy's chunk_size)
anchor: start
strict_length: false   # short episodes give one padded window (masked positions add no loss)
replicas: 2
write_source: generated
burn_in: 0
write_repeats: 1       # training writes applied 1 .. N times (drawn per call); 1: once, as at deployment
next_press_weight: 0.0    # λ of the next-press loss (training only; docs/objectives.md, "The next-press loss")
