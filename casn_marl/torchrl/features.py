"""Preprocessing of the flat worker observation for MLP policies and critics."""

from __future__ import annotations

import torch
from torch import nn

from ..world.rules import WORKER_OTHER_DIM, WORKER_OWN_DIM

__all__ = ["RelativeWorkerObservation"]


class RelativeWorkerObservation(nn.Module):
    """The flat worker observation (``observation_mode="flat"``) made relative to the
    worker, the others nearest first: the same size, for an MLP in front of it.

    Input ``[*, 12 + K * 6]`` (own row, the ``K = N + 1`` others' rows, their mask; see
    :mod:`casn_marl.observations`); output of the same shape: the goal relative to the
    worker (2), the rest of its own row from velocity on (10), the others' rows with
    position and velocity relative to the worker's, nearest first (absent rows 0, last),
    and the mask in that order. A small MLP learns to steer around the others far
    sooner from it than from world coordinates in slot order: the row to watch is always
    the first. No parameters.

    Args:
        n_others: ``K``, the rows of others (``max_humans + 1``: the workers and the robot).
    """

    def __init__(self, n_others: int):
        super().__init__()
        self.k = int(n_others)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        own_dim, row = WORKER_OWN_DIM, WORKER_OTHER_DIM
        if x.shape[-1] != own_dim + self.k * (row + 1):
            raise ValueError(
                f"RelativeWorkerObservation: expected {own_dim + self.k * (row + 1)} "
                f"features for n_others={self.k}, got {x.shape[-1]}"
            )
        own, rows = x[..., :own_dim], x[..., own_dim : own_dim + row * self.k]
        seen = x[..., own_dim + row * self.k :]
        rows = rows.unflatten(-1, (self.k, row))
        position, velocity = own[..., None, 0:2], own[..., None, 2:4]
        others = torch.cat(
            [rows[..., 0:2] - position, rows[..., 2:4] - velocity, rows[..., 4:]], -1
        )
        others = others * seen[..., None]
        # Nearest first: the row to watch is always the first, whichever slot it is.
        far = others[..., 0:2].norm(dim=-1).masked_fill(seen < 0.5, float("inf"))
        order = far.argsort(-1)
        others = others.gather(-2, order[..., None].expand_as(others))
        goal = own[..., 4:6] - own[..., 0:2]
        return torch.cat([goal, own[..., 2:], others.flatten(-2), seen.gather(-1, order)], -1)
