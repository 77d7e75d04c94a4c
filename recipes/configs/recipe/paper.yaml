# The paper's recipe (Sec. 4.1, App. A): T=4 adjacent frames, R=4 replicas, writes from the noised replicas.
name: paper
window: 4
stride: 1
anchor: random
strict_length: true
replicas: 4
write_source: noised
burn_in: 0
write_repeats: 1       # training writes applied 1 .. N times (drawn per call); 1: once, as at deployment
next_press_weight: 0.0    # λ of the next-press loss (training only; docs/objectives.md, "The next-press loss")
