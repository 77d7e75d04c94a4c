# Decision frames only: single frames one policy call apart (stride H, from the episode start), as the
# policy is called at deployment; R=4. For memoryless arms (Matched Base, the oracle): T=1 (no state to unroll).
name: decision
window: 1
stride: null           # null: H (the policy's chunk_size)
anchor: call           # windows start at decision frames (t = k·H)
strict_length: true
replicas: 4
write_source: noised
burn_in: 0
write_repeats: 1       # training writes applied 1 .. N times (drawn per call); 1: once, as at deployment
