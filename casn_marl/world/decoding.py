"""The robot's action decoding: an action index or command to a world velocity and
heading, for one action per env or every candidate at once. Part of the world's rules
(:mod:`casn_marl.world.rules` re-exports these names); torch tensors or numpy arrays
(:mod:`casn_marl.arrays`) except where marked torch-only.
"""

from __future__ import annotations

import math

from ..actions import robot_velocity
from ..arrays import namespace
from ..config import CrowdConfig
from .state import WorldState

__all__ = ["to_world_frame", "decode_action", "candidate_velocities"]


def to_world_frame(rows, state: WorldState, config: CrowdConfig):
    """Holonomic action rows ``[B, K, 2]`` rotated from ``state``'s goal frame when
    ``config.action_frame == "goal"`` (else unchanged)."""
    if config.action_frame != "goal":
        return rows
    xp = namespace(rows)
    to_goal = state.robot_goal - state.robot_position
    rot = xp.atan2(to_goal[:, 1], to_goal[:, 0])
    c, s = xp.cos(rot)[:, None], xp.sin(rot)[:, None]
    x, y = rows[..., 0], rows[..., 1]
    return xp.stack([x * c - y * s, x * s + y * c], -1)


def decode_action(action, state: WorldState, actions, config: CrowdConfig):
    """The robot's world velocity ``[B, 2]`` and heading ``[B]`` from an action.

    Discrete actions are indices ``[B]`` into the 81 CrowdNav ``actions [81, 2]``;
    continuous ones are velocities ``[B, 2]`` (holonomic) or ``(speed, rotation)`` rows
    (unicycle), clipped to v_pref. With ``action_frame="goal"`` holonomic velocities are
    in the goal frame (x toward the goal) and are rotated to the world here.
    """
    xp = namespace(state.robot_position)
    if config.robot_action == "discrete":
        rows = actions[xp.int64(action)]
    else:
        rows = xp.like_float(action, state.robot_position)
        if config.kinematics == "holonomic":
            speed = xp.norm(rows)[:, None]
            cap = state.robot_v_pref[:, None]
            rows = xp.where(speed > cap, rows * cap / xp.clamp_min(speed, 1e-12), rows)
        else:
            rows = xp.stack(
                [
                    xp.clip(rows[:, 0], 0, config.robot_v_pref),
                    xp.clip(rows[:, 1], -math.pi / 4, math.pi / 4),
                ],
                -1,
            )
    rows = to_world_frame(rows[:, None], state, config)[:, 0]
    return robot_velocity(rows, state.robot_heading, config.kinematics)


def candidate_velocities(state: WorldState, actions, config: CrowdConfig):
    """World velocity ``[B, A, 2]`` and heading ``[B, A]`` of every discrete action of
    ``actions [A, 2]`` from ``state`` ``[B]`` (torch-only): the decoding of
    :func:`decode_action`, for all candidates at once."""
    b, a = state.robot_position.shape[0], actions.shape[0]
    rows = to_world_frame(actions.expand(b, a, 2), state, config)
    v, heading = robot_velocity(
        rows.reshape(b * a, 2), state.robot_heading.repeat_interleave(a), config.kinematics
    )
    return v.reshape(b, a, 2), heading.reshape(b, a)
