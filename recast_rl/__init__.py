"""recast-rl: the RecastVLA policy (flow matching + shared fast-weight execution memory) for TorchRL."""

__version__ = "0.1.0"
