"""The workers' side of a step: their reward, events and outcomes, written once.

``worker_reward="goal"`` is CrowdNav's (a reward on the first arrival);
``worker_reward="progress"`` is the dense reward of the multi-agent mode
(:mod:`casn_marl.torchrl`'s ``workers_as_agents=True``). Like every rule in
:mod:`casn_marl.world.rules` (which re-exports these), each runs on the arrays it is
given: torch tensors, or numpy arrays with the same bits.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..arrays import namespace
from ..geometry import separation_along_step
from . import equipment as vehicles
from .courses import course_penalty
from .state import WorldState

__all__ = [
    "worker_goal_reward",
    "WorkerStep",
    "WORKER_EVENT_KEYS",
    "worker_equipment_collision",
    "worker_step",
    "worker_info",
]


def worker_goal_reward(position, goal, radius, active, reached, live, reward: float, final=None):
    """The workers' goal reward of a step.

    Args:
        position: ``[B, N, 2]`` the workers' positions after the step.
        goal, radius, active: ``[B, N, 2]``, ``[B, N]``, ``[B, N]`` the workers'.
        reached: ``[B, N]`` bool, who had reached their goal before this step.
        live: ``[B]`` bool, the envs that stepped.
        reward: the reward of reaching the goal (``config.worker_goal_reward``).
        final: ``[B, N]`` bool, whose goal ends their trip (:func:`advance_waypoints`;
            None: everyone's): a worker at a point of its plan short of the end is not at
            its goal.

    Returns:
        ``(worker_reward [B, N], at_goal [B, N])``: ``reward`` for the active workers of
        live envs that are at their goal for the first time, and who is at the goal now
        (to merge into ``reached``).
    """
    xp = namespace(position)
    at_goal = (xp.norm(position - goal) < radius) & active
    if final is not None:
        at_goal = at_goal & final
    first = at_goal & ~reached & live[:, None]
    return xp.like_float(first, position) * reward, at_goal


class WorkerStep(NamedTuple):
    """The workers' side of a step (:func:`worker_step`), each ``[B, N]``.

    Attributes:
        reward: each worker's reward (0 for inactive slots, envs that did not step and,
            under ``worker_reward="progress"``, workers already at their goal).
        at_goal: who is at the goal now (to merge into ``reached``).
        arrived: who reached the goal for the first time in this step.
        collision_worker: who overlaps another active worker after the step.
        collision_robot: who collided with the robot along the step.
        collision_equipment: who collided with a moving vehicle along the step
            (:func:`worker_equipment_collision`; all False without equipment).

    The collisions are computed only where they matter (``worker_reward="progress"``
    or ``episode_end="workers"``), else all False.
    """

    reward: torch.Tensor
    at_goal: torch.Tensor
    arrived: torch.Tensor
    collision_worker: torch.Tensor
    collision_robot: torch.Tensor
    collision_equipment: torch.Tensor


#: The workers' own per-step events (:class:`WorkerStep` but its reward), ``[B, N]`` bool:
#: ``StepResult.worker_info`` and the TorchRL view's ``("worker", "info")`` entries.
WORKER_EVENT_KEYS = WorkerStep._fields[1:]


def worker_equipment_collision(state: WorldState, velocity, time_step: float):
    """``[B, N]`` bool: who collides with an active vehicle along the step, the closest
    approach (:func:`~casn_marl.geometry.separation_along_step`) of each worker moving
    from ``state.position`` at its step's ``velocity [B, N, 2]`` and each vehicle at its
    own (``state.equipment_*``, ``[B, Q]``) below 0. None without equipment (``Q = 0``)."""
    if not vehicles.has_equipment(state):
        return None
    separation = separation_along_step(
        state.position, velocity, state.radius, state.equipment_position[:, None],
        state.equipment_velocity[:, None], state.equipment_radius[:, None], time_step,
    )  # fmt: skip
    hit = (separation < 0) & state.equipment_active[:, None]  # [B, N, Q]
    return namespace(separation).any(hit, -1)


def worker_step(
    state: WorldState, position, velocity, separation, reached, live, config, final=None
):
    """The workers' reward and events of one step: the one worker reward rule.

    ``config.worker_reward`` picks the reward: ``"goal"`` (:func:`worker_goal_reward`:
    ``worker_goal_reward`` on the first arrival, else 0; the default) or ``"progress"``, a
    dense reward for multi-agent learners: per step, ``worker_progress_weight`` times the
    distance gained toward the goal (m), ``worker_goal_bonus`` on the first arrival,
    ``worker_collision_penalty`` when overlapping another worker after the step,
    ``worker_robot_collision_penalty`` on a collision with the robot along the step,
    ``worker_equipment_collision_penalty`` on one with a moving vehicle along the step
    (:func:`worker_equipment_collision`; never without equipment),
    ``-worker_comfort_weight`` times the change of velocity (m/s),
    ``-worker_personal_space_weight`` per metre inside the others' personal space, and
    ``-worker_course_weight`` times :func:`~casn_marl.world.courses.course_penalty`: the
    worker's share, summed over the other workers, of how deeply they would overlap within
    ``worker_course_horizon`` seconds at their velocities (0 to 1 a pair), a penalty for
    steering into a collision paid on the step that sets the course. A worker already at
    its goal before the step gets 0.

    Args:
        state: ``[B]`` the world before the step.
        position, velocity: ``[B, N, 2]`` the workers' after the step.
        separation: ``[B, N]`` each worker's separation from the robot along the step.
        reached: ``[B, N]`` bool, who had reached the goal before the step.
        live: ``[B]`` bool, the envs that stepped.
        config: the :class:`~casn_marl.config.CrowdConfig`.
        final: ``[B, N]`` bool, whose goal ends their trip (see :func:`worker_goal_reward`).

    Returns:
        A :class:`WorkerStep`.
    """
    xp = namespace(separation)
    active = state.active
    live_slot = active & live[:, None]
    reward, at_goal = worker_goal_reward(
        position, state.goal, state.radius, active, reached, live, config.worker_goal_reward,
        final,
    )  # fmt: skip
    arrived = at_goal & ~reached & live[:, None]
    if config.worker_reward == "goal" and config.episode_end == "robot":
        # CrowdNav's mode reads no worker event: none is computed in its hot path.
        none = xp.zeros_like(arrived)
        return WorkerStep(reward, at_goal, arrived, none, none, none)
    # Pairs overlapping after the step: [B, N, N], a worker's own pair excluded.
    gap = xp.norm(position[:, :, None, :] - position[:, None, :, :])
    touching = gap < state.radius[:, :, None] + state.radius[:, None, :]
    touching = touching & active[:, :, None] & active[:, None, :]
    others = xp.sum(xp.like_float(touching, position), -1) - xp.like_float(active, position)
    collision_worker = (others > 0.5) & live_slot
    collision_robot = (separation < 0) & live_slot
    vehicle = worker_equipment_collision(state, velocity, config.time_step)
    collision_equipment = xp.zeros_like(arrived) if vehicle is None else vehicle & live_slot
    if config.worker_reward == "progress":
        progress = xp.norm(state.position - state.goal) - xp.norm(position - state.goal)
        dense = config.worker_progress_weight * progress
        dense = dense + config.worker_goal_bonus * xp.like_float(arrived, position)
        dense = dense + config.worker_collision_penalty * xp.like_float(collision_worker, position)
        dense = dense + config.worker_robot_collision_penalty * xp.like_float(
            collision_robot, position
        )
        if vehicle is not None:  # a site with vehicles: the open world adds no term
            dense = dense + config.worker_equipment_collision_penalty * xp.like_float(
                collision_equipment, position
            )
        if config.worker_comfort_weight:
            change = xp.norm(velocity - state.velocity)
            dense = dense - config.worker_comfort_weight * change
        if config.worker_personal_space:
            # Metres inside the others' personal space (surface gap below it), summed.
            surface = gap - (state.radius[:, :, None] + state.radius[:, None, :])
            inside = xp.clamp_min(config.worker_personal_space - surface, 0.0)
            others = xp.eye(gap.shape[-1], gap) < 0.5
            pair = active[:, :, None] & active[:, None, :] & others
            inside = xp.sum(xp.where(pair, inside, 0.0), -1)
            dense = dense - config.worker_personal_space_weight * inside
        if config.worker_course_weight:
            course = course_penalty(
                position, velocity, state.radius, active, config.worker_course_horizon
            )
            dense = dense - config.worker_course_weight * course
        reward = xp.where(live_slot & ~reached, dense, 0.0)
    return WorkerStep(
        reward, at_goal, arrived, collision_worker, collision_robot, collision_equipment
    )


def worker_info(workers, done, reached, active) -> dict:
    """The :class:`~casn_marl.world.StepResult` ``worker_info`` of a :class:`WorkerStep`,
    with ``ended``: each worker's outcome is settled in this step (its first arrival, or the
    env's end, ``done [B]``, for an active worker not arrived; ``reached``: after the step).
    Once per worker and episode, so a logger's mean of ``arrived`` over that of ``ended``
    is the goal rate of the worker-episodes that ended."""
    info = {k: getattr(workers, k) for k in WORKER_EVENT_KEYS}
    info["ended"] = workers.arrived | (done[:, None] & active & ~reached)
    return info
