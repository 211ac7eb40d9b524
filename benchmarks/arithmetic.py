"""The arithmetic limit of an update step, for the update benchmarks: its FLOP count from the
shapes, and this machine's float32 matmul peak measured in the same process.

FLOPs counted: every matmul of the forward (2 * rows * in * out per layer and member), the
backward's two matmuls per layer (the input gradient of a network's first layer is not needed
and not counted), and 15 per trained parameter for clipping and Adam. Elementwise work of the
loss (activations, log-probabilities) is left out: it is small beside the matmuls, so the count
is a slight underestimate and the achieved rates a slight underestimate too.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import torch

PER_PARAMETER = 15  # clipping (square, sum, scale) and Adam (moments, sqrt, divide, update)


def mlp_flops(
    rows: int, sizes: Sequence[int], forward_passes: int = 1, backward: bool = True, input_grad: bool = False
) -> float:
    """FLOPs of one member's MLP ``sizes = [in, h1, ..., out]`` on ``rows`` inputs: forward
    ``forward_passes`` times, and one backward when ``backward`` (weights' and hidden inputs'
    gradients; the first layer's input gradient only with ``input_grad``, as when an actor's
    action feeds a critic)."""
    layers = list(zip(sizes[:-1], sizes[1:]))
    fwd = sum(2 * rows * i * o for i, o in layers)
    total = forward_passes * fwd
    if backward:
        total += 2 * fwd - (0 if input_grad else 2 * rows * layers[0][0] * layers[0][1])
    return float(total)


def mlp_parameters(sizes: Sequence[int]) -> int:
    return sum(i * o + o for i, o in zip(sizes[:-1], sizes[1:]))


def matmul_peak_gflops(threads: int, size: int = 1024, seconds: float = 0.5) -> float:
    """float32 GFLOP/s of a ``size``-square matmul at ``threads`` torch threads (the best of a few)."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        a, b = torch.randn(size, size), torch.randn(size, size)
        for _ in range(2):
            a @ b
        best = 0.0
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            start = time.perf_counter()
            for _ in range(4):
                a @ b
            best = max(best, 4 * 2 * size**3 / (time.perf_counter() - start) / 1e9)
        return best
    finally:
        torch.set_num_threads(before)
