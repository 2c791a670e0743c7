"""State values for GAE in about one pass of the value network instead of two.

TorchRL's :class:`~torchrl.objectives.value.GAE` with a value network evaluates it on the
batch's observations and again on its ``("next", ...)`` observations: two full passes. In
a collector's ``[B, T]`` batch the next observation of step ``t`` *is* the observation of
step ``t + 1`` unless the episode ended at ``t`` (the env reset in between) or ``t`` is the
batch's last step. So :func:`bootstrap_values` runs the network once on every observation
and once more only on the next observations it cannot shift in: the last step, and the
steps that ended by truncation (timeouts, whose next value still bootstraps). Terminated
steps get a next value of 0, which GAE multiplies by ``1 - terminated`` anyway.

TorchRL's own ``shifted=True`` does the same with a fixed budget of inserted next
observations and drops the samples it displaces (a ``"shifted_valid"`` mask the loss must
then honour); here no sample is dropped. GAE then runs with ``value_network=None`` and
reads both values from the batch. ``tests/training/test_trpo.py`` pins the result to TorchRL's two
passes.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["bootstrap_values"]


def _per_step(flag: torch.Tensor, batch_dims: int) -> torch.Tensor:
    """``[*batch, ...]`` bool -> ``[*batch]``, True where any trailing entry is."""
    return flag.reshape(*flag.shape[:batch_dims], -1).any(-1)


@torch.no_grad()
def bootstrap_values(
    value: TensorDictModuleBase,
    batch: TensorDictBase,
    *,
    done_key: NestedKey = "done",
    terminated_key: NestedKey = "terminated",
) -> None:
    """Write ``V(s_t)`` and ``V(s_{t+1})`` into a collected batch, for GAE without a network.

    Args:
        value: a value module; its first out key (e.g. ``("robot", "state_value")``) is
            written at the root and under ``"next"``.
        batch: ``[..., T]`` (time last), as a collector returns it, with ``("next",
            done_key)`` and ``("next", terminated_key)`` flags.
        done_key, terminated_key: the flags' keys under ``"next"``.
    """
    value_key = value.out_keys[0]
    in_keys = value.in_keys
    dims = batch.ndim
    flat = batch.select(*in_keys, strict=False).reshape(-1)  # optional obstacle rows
    v = value(flat).get(value_key)
    v = v.reshape(*batch.shape, *v.shape[1:])  # [..., T, *value dims]

    done = _per_step(batch.get(("next", done_key)), dims)
    terminated = _per_step(batch.get(("next", terminated_key)), dims)
    needs_next = done & ~terminated  # truncated: bootstrap from the true next observation
    needs_next[..., -1] = ~terminated[..., -1]

    next_v = torch.zeros_like(v)
    # v[t + 1] for the steps that did not end; ended steps get theirs below or stay 0.
    t = batch.shape[-1]
    next_v.narrow(dims - 1, 0, t - 1).copy_(v.narrow(dims - 1, 1, t - 1))
    next_v[done] = 0.0
    if bool(needs_next.any()):
        nxt = batch.get("next").select(*in_keys, strict=False)[needs_next]
        next_v[needs_next] = value(nxt).get(value_key)
    batch.set(value_key, v)
    batch.set(("next", *((value_key,) if isinstance(value_key, str) else value_key)), next_v)
