"""Observation layouts shared by the views: ``"dict"`` (named parts) or ``"flat"`` (one
float vector per agent, for MLP-only clients: CleanRL, SuperSuit, TorchRL's MAPPO).

A flat observation is the dict's parts, each flattened, concatenated in a fixed order,
masks as 0.0 / 1.0:

* robot: ``robot_state [6]``, ``workers [N * k]`` (row by row), ``worker_mask [N]``;
  ``6 + N * (k + 1)`` floats (``k`` from :func:`~casn_marl.world.rules.worker_row_dim`);
  in a world with obstacles then the obstacle parts (:func:`robot_part_shapes`):
  ``obstacles [K * k]``, ``obstacle_mask [K]`` and/or ``lidar [L]``; in a world with
  ``Q`` equipment slots then ``equipment [Q * k]`` and ``equipment_mask [Q]``; under
  ``robot_action_mask`` last ``action_mask [81]``;
* worker: ``own [12]``, ``others [(N + 1) * 5]``, ``others_mask [N + 1]``;
  ``12 + (N + 1) * 6`` floats.

The global state (PettingZoo's ``state()``, for centralised critics) is one row per
agent, the robot first and then the ``N`` worker slots, each row the parts of
:data:`STATE_PARTS` in the world frame (:data:`STATE_ROW_DIM` floats; see
:func:`global_state`): ``(N + 1) * 14`` floats.
"""

from __future__ import annotations

import math

import torch

from .actions import N_ACTIONS
from .config import CrowdConfig
from .world import ROBOT_STATE_DIM, WORKER_OTHER_DIM, WORKER_OWN_DIM, worker_row_dim

__all__ = [
    "OBSERVATION_MODES",
    "ROBOT_PARTS",
    "WORKER_PARTS",
    "check_observation_mode",
    "robot_part_shapes",
    "robot_parts",
    "robot_flat_dim",
    "worker_flat_dim",
    "flatten",
    "STATE_PARTS",
    "STATE_ROW_DIM",
    "state_dim",
    "global_state",
]

#: The accepted ``observation_mode`` values.
OBSERVATION_MODES = ("dict", "flat")
#: The robot's parts in flat order.
ROBOT_PARTS = ("robot_state", "workers", "worker_mask")
#: A worker's parts in flat order.
WORKER_PARTS = ("own", "others", "others_mask")
#: The parts of one agent's row of the global state, in order, with their widths: position
#: (2), velocity (2), goal (2), radius, v_pref, heading (the robot's; 0 for workers), type
#: one-hot (3; zeros for the robot), work-zone radius (0 for the robot), active (1.0 / 0.0).
STATE_PARTS = (
    ("position", 2),
    ("velocity", 2),
    ("goal", 2),
    ("radius", 1),
    ("v_pref", 1),
    ("heading", 1),
    ("type", 3),
    ("zone", 1),
    ("active", 1),
)
#: Floats per agent row of the global state.
STATE_ROW_DIM = sum(width for _, width in STATE_PARTS)


def check_observation_mode(mode) -> str:
    """``mode`` if it is one of :data:`OBSERVATION_MODES`, else a ValueError naming it."""
    if not isinstance(mode, str) or mode not in OBSERVATION_MODES:
        raise ValueError(f"observation_mode: expected 'dict' or 'flat', got {mode!r}")
    return mode


def robot_part_shapes(
    config: CrowdConfig, obstacles: bool = False, equipment: int = 0
) -> dict[str, tuple]:
    """The robot's observation parts, name -> unbatched shape, in flat order: the
    :data:`ROBOT_PARTS`, then in a world with ``obstacles`` (its
    :attr:`~casn_marl.world.CrowdWorld.obstacles` is not None) the obstacle parts of
    ``config.robot_obstacle_view`` (:func:`~casn_marl.world.obstacles.obstacle_parts`),
    then in a world of ``equipment`` slots (``Q > 0``, :mod:`casn_marl.world.equipment`)
    ``equipment [Q, k]`` and ``equipment_mask [Q]``, then under ``robot_action_mask``
    ``action_mask [81]``."""
    from .world.obstacles import obstacle_parts

    n, k = config.max_humans, worker_row_dim(config.observe_worker_type)
    shapes = {"robot_state": (ROBOT_STATE_DIM,), "workers": (n, k), "worker_mask": (n,)}
    if obstacles:
        shapes.update(obstacle_parts(config, k))
    if equipment:
        shapes.update(equipment=(equipment, k), equipment_mask=(equipment,))
    if config.robot_action_mask:
        shapes["action_mask"] = (N_ACTIONS,)
    return shapes


def robot_parts(
    config: CrowdConfig, obstacles: bool = False, equipment: int = 0
) -> tuple[str, ...]:
    """The robot's parts in flat order (:func:`robot_part_shapes`)."""
    return tuple(robot_part_shapes(config, obstacles, equipment))


def robot_flat_dim(config: CrowdConfig, obstacles: bool = False, equipment: int = 0) -> int:
    """Length of the robot's flat observation: ``6 + N * (k + 1)``, plus the obstacle
    parts' in a world with ``obstacles`` and ``equipment * (k + 1)`` with equipment."""
    shapes = robot_part_shapes(config, obstacles, equipment)
    return sum(math.prod(shape) for shape in shapes.values())


def worker_flat_dim(config: CrowdConfig) -> int:
    """Length of a worker's flat observation: ``12 + (N + 1) * 6``."""
    return WORKER_OWN_DIM + (config.max_humans + 1) * (WORKER_OTHER_DIM + 1)


def flatten(parts: dict[str, torch.Tensor], order: tuple[str, ...], lead: int) -> torch.Tensor:
    """The parts ``[*L, ...]`` (``L``: the first ``lead`` dims) as one ``[*L, D]`` tensor
    of the first part's float dtype, in ``order``; bool masks become 0.0 / 1.0."""
    first = parts[order[0]]
    shape = first.shape[:lead]
    return torch.cat([parts[k].reshape(*shape, -1).to(first.dtype) for k in order], dim=-1)


def state_dim(config: CrowdConfig) -> int:
    """Length of the global state: ``(N + 1) * 14``, the robot's row and ``N`` slots."""
    return (config.max_humans + 1) * STATE_ROW_DIM


def global_state(world) -> torch.Tensor:
    """The global state ``[B, (N + 1) * 14]`` of a :class:`~casn_marl.world.world.CrowdWorld`, in
    its float dtype: the robot's row, then each worker slot's (:data:`STATE_PARTS`, world
    frame). A slot absent from its episode is a row of zeros (``active`` 0.0 included)."""
    b, n, f, dev = world.batch_size, world.config.max_humans, world.dtype, world.device
    robot = {
        "position": world.robot_position[:, None],
        "velocity": world.robot_velocity[:, None],
        "goal": world.robot_goal[:, None],
        "radius": world.robot_radius[:, None],
        "v_pref": world.robot_v_pref[:, None],
        "heading": world.robot_heading[:, None],
        "type": torch.zeros(b, 1, 3, dtype=f, device=dev),
        "zone": torch.zeros(b, 1, dtype=f, device=dev),
        "active": torch.ones(b, 1, dtype=f, device=dev),
    }
    workers = {
        "position": world.position,
        "velocity": world.velocity,
        "goal": world.goal,
        "radius": world.radius,
        "v_pref": world.v_pref,
        "heading": torch.zeros(b, n, dtype=f, device=dev),
        "type": torch.nn.functional.one_hot(world.worker_type, 3),
        "zone": world.worker_zone(),
        "active": world.active,
    }
    order = tuple(name for name, _ in STATE_PARTS)
    rows = flatten(workers, order, lead=2) * world.active[..., None]  # [B, N, 14]
    rows = torch.cat([flatten(robot, order, lead=2), rows], dim=1)  # [B, N + 1, 14]
    return rows.reshape(b, -1)
