"""The ORCA robot baseline: the robot runs ORCA towards its goal among workers that
do not see it (CrowdNav's test setting, safety space 0), so it gets hit."""

from __future__ import annotations

import torch

from .humans.policies import RADIUS_INFLATION

__all__ = ["ORCARobot"]


class ORCARobot:
    """Robot velocities ``[B, 2]`` from one batched ORCA call with the robot as slot N.

    The robot sees every active worker with its current velocity; its preferred
    velocity points to the goal capped at unit length (CrowdNav's ORCA policy). Use with
    ``robot_action="continuous"`` and holonomic kinematics.

    Args:
        safety_space: added to every agent's ORCA radius, the robot's and each worker's,
            as CrowdNav's ``policy/orca.py`` does (it tests with 0; its imitation
            demonstrations use 0.15, so the robot keeps about 0.3 m more clearance).
    """

    def __init__(self, safety_space: float = 0.0):
        self.safety_space = safety_space

    def __call__(self, world) -> torch.Tensor:
        from .orca import orca_velocities

        cfg = world.config
        to_goal = world.robot_goal - world.robot_position
        dist = torch.linalg.vector_norm(to_goal, dim=-1, keepdim=True)
        pref = torch.where(dist > 1, to_goal / dist.clamp_min(1e-12), to_goal)
        pos = torch.cat([world.position, world.robot_position[:, None]], dim=1)
        vel = torch.cat([world.velocity, world.robot_velocity[:, None]], dim=1)
        prefs = torch.cat([torch.zeros_like(world.velocity), pref[:, None]], dim=1)
        radius = torch.cat([world.radius, world.robot_radius[:, None]], dim=1)
        radius = radius + (RADIUS_INFLATION + self.safety_space)
        speed = torch.cat([world.v_pref, world.robot_v_pref[:, None]], dim=1)
        active = torch.cat([world.active, torch.ones_like(world.active[:, :1])], dim=1)
        v = orca_velocities(
            pos,
            vel,
            prefs,
            radius,
            speed,
            active,
            time_step=cfg.time_step,
            neighbor_dist=cfg.neighbor_dist,
            max_neighbors=cfg.max_neighbors,
            time_horizon=cfg.time_horizon,
        )
        return v[:, -1]
