"""Counter-based random numbers: a pure function of (seed, stream, counter).

Why not ``torch.Generator``: every environment's crowd must follow from its own
seed alone, whatever batch it sits in, whichever env is reset alongside it, and on
CPU or CUDA alike. A stateless integer hash gives exactly that, fully vectorised.
All arithmetic stays below 2**63 so int64 never overflows on any device.

Every int64 seed, negative ones included, names its own stream: two seeds that differ
give different numbers (no two seeds of ``[-2**63, 2**63)`` alias).
"""

from __future__ import annotations

import torch

__all__ = ["uniform"]

_MASK32 = 0xFFFFFFFF
# Odd multipliers below 2**31 keep the 32-bit x 31-bit products exact in int64.
_M1 = 0x7FEB352D
_M2 = 0x6C8E9CF5
_GOLDEN = 0x1E3779B9


def _mix32(x: torch.Tensor) -> torch.Tensor:
    """A 32-bit avalanche hash (lowbias32-style), int64 in, int64 in [0, 2**32) out."""
    x = x & _MASK32
    x = x ^ (x >> 16)
    x = (x * _M1) & _MASK32
    x = x ^ (x >> 15)
    x = (x * _M2) & _MASK32
    x = x ^ (x >> 16)
    return x


def uniform(seed: torch.Tensor, *counters: torch.Tensor | int, dtype=torch.float32) -> torch.Tensor:
    """Uniform numbers in [0, 1) that depend only on ``seed`` and ``counters``.

    Args:
        seed: integer tensor (any shape, broadcastable with the counters), any int64.
        *counters: integer tensors or ints naming the stream (slot, attempt, component...).
        dtype: floating dtype of the result.

    Returns:
        A tensor of the broadcast shape of ``seed`` and ``counters``.
    """
    seed = torch.as_tensor(seed).to(torch.int64)
    high = (seed >> 32) & _MASK32
    x = _mix32(seed ^ high)
    for c in counters:
        c = torch.as_tensor(c, device=seed.device).to(torch.int64)
        x = _mix32(x ^ _mix32(c + _GOLDEN))
    # The high word enters again at the end: seeds whose 32-bit fold above coincides
    # (0, -1, 2**32 + 1...) still differ at every number, since _mix32 is a bijection.
    # It is 0 for seeds in [0, 2**32), whose numbers are unchanged by it.
    x = _mix32((x + _GOLDEN) ^ high)
    # 24 random bits: exact in float32, uniform on [0, 1).
    return ((x >> 8).to(torch.float64) / float(1 << 24)).to(dtype)
