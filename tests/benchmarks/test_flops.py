"""``recast_rl.benchmarks.flops`` counts what ``torch.utils.flop_counter.FlopCounterMode`` counts, where both run."""


import torch
from torch.utils.flop_counter import FlopCounterMode

from recast_rl.benchmarks.flops import count_flops


def _step(model: torch.nn.Module, x: torch.Tensor) -> None:
    """A forward with a linear layer, a batched matmul and attention, and its backward."""
    h = model(x)  # [B, L, D]
    scores = torch.nn.functional.scaled_dot_product_attention(h, h, h)  # [B, L, D]
    (scores @ h.transpose(-1, -2)).sum().backward()


def test_count_flops_equals_flop_counter_mode_on_a_forward_and_backward():
    torch.manual_seed(0)
    model, x = torch.nn.Linear(16, 16), torch.randn(3, 5, 16)
    with FlopCounterMode(display=False) as counter:
        _step(model, x)
    expected = counter.get_total_flops()
    assert expected > 0
    assert count_flops(_step, model, x) == expected


def test_count_flops_counts_no_grad_calls_inside_a_graph():
    """What FlopCounterMode's module tracker asserts on in the generated-writes step: a no-grad module call
    inside a forward that builds a graph. Counted as the same call with a graph."""
    torch.manual_seed(0)
    model, x = torch.nn.Linear(16, 16), torch.randn(3, 5, 16)

    def mixed(model, x):
        with torch.no_grad():
            model(x)
        model(x).sum().backward()

    def plain(model, x):
        model(x)
        model(x).sum().backward()

    assert count_flops(mixed, model, x) == count_flops(plain, model, x) > 0
