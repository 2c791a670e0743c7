"""Separation along a step, the single source of collisions and work-zone violations."""

from __future__ import annotations

import torch

from .arrays import namespace

__all__ = ["separation_along_step"]


def separation_along_step(
    robot_position: torch.Tensor,
    robot_velocity: torch.Tensor,
    robot_radius: torch.Tensor,
    human_position: torch.Tensor,
    human_velocity: torch.Tensor,
    human_radius: torch.Tensor,
    time_step: float,
) -> torch.Tensor:
    """Closest surface-to-surface approach between the robot and each worker during one step.

    As CrowdNav does: the relative motion over ``time_step`` uses each worker's *current*
    velocity and the robot's commanded velocity; the minimum over the segment of the
    centre distance, minus both radii, is the separation (``d_min`` of eq. 3).
    Negative means a collision.

    Args:
        robot_position: ``[..., 2]``.
        robot_velocity: ``[..., 2]`` the robot's action for this step.
        robot_radius: ``[...]``.
        human_position: ``[..., N, 2]``.
        human_velocity: ``[..., N, 2]`` the workers' velocities before the step.
        human_radius: ``[..., N]``.
        time_step: seconds.

    Leading dims ``[...]`` broadcast (``[B]``, or the robot's ``[B, A]`` candidates
    against the workers' ``[B, 1]``). Torch tensors or numpy arrays
    (:mod:`casn_marl.arrays`).

    Returns:
        ``[..., N]`` separations in metres.
    """
    xp = namespace(human_position)
    p = human_position - robot_position[..., None, :]
    d = (human_velocity - robot_velocity[..., None, :]) * time_step
    # Point-to-segment distance from the origin to p + s*d, s in [0, 1].
    dd = (d * d).sum(-1)
    s = xp.where(dd > 0, -(p * d).sum(-1) / xp.clamp_min(dd, 1e-12), 0.0)
    closest = p + xp.clip(s, 0.0, 1.0)[..., None] * d
    return xp.norm(closest) - robot_radius[..., None] - human_radius
