"""Observation layouts shared by the views: ``"dict"`` (named parts) or ``"flat"`` (one
float vector per agent, for MLP-only clients: CleanRL, SuperSuit, TorchRL's MAPPO).

A flat observation is the dict's parts, each flattened, concatenated in a fixed order,
masks as 0.0 / 1.0:

* robot: ``robot_state [6]``, ``workers [N * k]`` (row by row), ``worker_mask [N]``;
  ``6 + N * (k + 1)`` floats (``k`` from :func:`~casn_marl.core.worker_row_dim`);
* worker: ``own [12]``, ``others [(N + 1) * 5]``, ``others_mask [N + 1]``;
  ``12 + (N + 1) * 6`` floats.
"""

from __future__ import annotations

import torch

from .config import CrowdConfig
from .core import ROBOT_STATE_DIM, WORKER_OTHER_DIM, WORKER_OWN_DIM, worker_row_dim

__all__ = [
    "OBSERVATION_MODES",
    "ROBOT_PARTS",
    "WORKER_PARTS",
    "check_observation_mode",
    "robot_flat_dim",
    "worker_flat_dim",
    "flatten",
]

#: The accepted ``observation_mode`` values.
OBSERVATION_MODES = ("dict", "flat")
#: The robot's parts in flat order.
ROBOT_PARTS = ("robot_state", "workers", "worker_mask")
#: A worker's parts in flat order.
WORKER_PARTS = ("own", "others", "others_mask")


def check_observation_mode(mode) -> str:
    """``mode`` if it is one of :data:`OBSERVATION_MODES`, else a ValueError naming it."""
    if not isinstance(mode, str) or mode not in OBSERVATION_MODES:
        raise ValueError(f"observation_mode: expected 'dict' or 'flat', got {mode!r}")
    return mode


def robot_flat_dim(config: CrowdConfig) -> int:
    """Length of the robot's flat observation: ``6 + N * (k + 1)``."""
    n = config.max_humans
    return ROBOT_STATE_DIM + n * (worker_row_dim(config.observe_worker_type) + 1)


def worker_flat_dim(config: CrowdConfig) -> int:
    """Length of a worker's flat observation: ``12 + (N + 1) * 6``."""
    return WORKER_OWN_DIM + (config.max_humans + 1) * (WORKER_OTHER_DIM + 1)


def flatten(parts: dict[str, torch.Tensor], order: tuple[str, ...], lead: int) -> torch.Tensor:
    """The parts ``[*L, ...]`` (``L``: the first ``lead`` dims) as one ``[*L, D]`` tensor
    of the first part's float dtype, in ``order``; bool masks become 0.0 / 1.0."""
    first = parts[order[0]]
    shape = first.shape[:lead]
    return torch.cat([parts[k].reshape(*shape, -1).to(first.dtype) for k in order], dim=-1)
