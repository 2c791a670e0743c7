"""CrowdNav's robot action sets and their conversion to velocities (one implementation)."""

from __future__ import annotations

import math

import torch

from .arrays import namespace

__all__ = ["N_SPEEDS", "N_ROTATIONS", "N_ACTIONS", "action_table", "robot_velocity"]

N_SPEEDS = 5
N_ROTATIONS = 16
#: stop, plus 16 rotations x 5 speeds.
N_ACTIONS = 1 + N_SPEEDS * N_ROTATIONS


def speeds(v_pref: float = 1.0) -> list[float]:
    """CrowdNav's exponentially spaced speeds ``(e^((i+1)/5) - 1) / (e - 1) * v_pref``."""
    return [(math.exp((i + 1) / N_SPEEDS) - 1) / (math.e - 1) * v_pref for i in range(N_SPEEDS)]


def action_table(
    kinematics: str = "holonomic", v_pref: float = 1.0, *, dtype=torch.float32, device=None
) -> torch.Tensor:
    """The 81 actions as a ``[81, 2]`` table.

    Holonomic rows are world-frame velocities ``(vx, vy)`` over ``linspace(0, 2pi, 16)``
    (endpoint excluded); unicycle rows are ``(speed, rotation)`` over
    ``linspace(-pi/4, pi/4, 16)``. Row 0 is stop; rows follow CrowdNav's
    ``itertools.product(rotations, speeds)`` order.
    """
    if kinematics == "holonomic":
        rotations = [2 * math.pi * k / N_ROTATIONS for k in range(N_ROTATIONS)]
    elif kinematics == "unicycle":
        rotations = [
            -math.pi / 4 + (math.pi / 2) * k / (N_ROTATIONS - 1) for k in range(N_ROTATIONS)
        ]
    else:
        raise ValueError(f"kinematics: unknown {kinematics!r}")
    rows = [(0.0, 0.0)]
    for rotation in rotations:
        for speed in speeds(v_pref):
            if kinematics == "holonomic":
                rows.append((speed * math.cos(rotation), speed * math.sin(rotation)))
            else:
                rows.append((speed, rotation))
    return torch.tensor(rows, dtype=dtype, device=device)


def robot_velocity(
    action_rows: torch.Tensor, heading: torch.Tensor, kinematics: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """World velocity ``[B, 2]`` and new heading ``[B]`` from action rows ``[B, 2]``.

    Holonomic rows are velocities and keep the heading (as CrowdNav). Unicycle rows are
    ``(speed, rotation)``: the heading turns first, then the robot moves along it.
    Torch tensors or numpy arrays (:mod:`casn_marl.arrays`).
    """
    if kinematics == "holonomic":
        return action_rows, heading
    xp = namespace(action_rows)
    new_heading = xp.remainder(heading + action_rows[:, 1], 2 * math.pi)
    v = action_rows[:, 0:1] * xp.stack([xp.cos(new_heading), xp.sin(new_heading)], -1)
    return v, new_heading
