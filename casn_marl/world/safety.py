"""The robot's safe actions (``robot_action_mask``): which candidate commands the step's
own collision rule lets it take, one step ahead (exact) or two (the second step on the
others' current velocities), and, under ``robot_action_mask_zones``, which of those keep
out of every work zone (the metrics' rule, exact).

Torch-only: the rules these call (:func:`~casn_marl.world.rules.step_separations`'
geometry, :func:`~casn_marl.world.rules.step_outcomes`) are the step's, applied to each
candidate; nothing here re-derives a collision.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from ..config import CrowdConfig
from ..geometry import separation_along_step
from . import equipment as vehicles
from .decoding import candidate_velocities
from .obstacles import Obstacles, obstacle_separation, point_segment_distance
from .rules import Outcome, reaches_goal, step_outcomes
from .state import WorldState

__all__ = [
    "candidate_outcomes",
    "collision_free",
    "needs_worker_commands",
    "outside_zones_two_steps",
    "outside_zones_where_possible",
    "robot_action_mask",
    "safe_actions",
    "safe_actions_two_steps",
    "zone_free",
]


def candidate_outcomes(state: WorldState, robot_velocity, config: CrowdConfig) -> Outcome:
    """The :class:`~casn_marl.world.rules.Outcome` ``[B, A]`` of each candidate command
    ``robot_velocity [B, A, 2]`` from ``state`` (``[B]``), by the step's own rule (the closest
    approaches of :func:`~casn_marl.world.rules.step_separations`, then
    :func:`~casn_marl.world.rules.step_outcomes`). The step's collision reads only the
    current state and the robot's command (the others move on their current velocities
    within it), so this is the outcome the world's next step gives each action.

    Only the (env, worker), (env, segment) and (env, vehicle) pairs within the step's
    reach are measured (each body moves ``|v| dt`` at most, so a farther one cannot be
    touched), and each env's nearest approach over them goes to ``step_outcomes``."""
    dt = config.time_step
    b = robot_velocity.shape[0]
    speed = torch.linalg.vector_norm(robot_velocity, dim=-1).amax(-1)  # [B], the fastest
    position, radius = state.robot_position, state.robot_radius

    bodies = lambda *body: _nearest_approach(state, robot_velocity, speed, dt, *body)
    workers = bodies(state.position, state.velocity, state.radius, state.active)
    segments = None
    if state.obstacles is not None:
        edges = state.obstacles.segments
        distance = point_segment_distance(position[:, None], edges[..., 0, :], edges[..., 1, :])
        near = state.obstacles.mask & (distance < (radius + speed * dt)[:, None] + 1e-6)
        env, edge = near.nonzero(as_tuple=True)
        one = Obstacles(edges[env, edge][:, None, None], near[env, edge][:, None, None])
        segments = _nearest(
            b,
            env,
            obstacle_separation(position[env][:, None], robot_velocity[env],
                                radius[env][:, None], one, dt),
        )  # fmt: skip
    equipment = None
    if vehicles.has_equipment(state):  # the vehicles' rule is the workers' (equipment.py)
        equipment = bodies(state.equipment_position, state.equipment_velocity,
                           state.equipment_radius, state.equipment_active)  # fmt: skip
    state = state.unsqueeze(1)  # [B, 1]: against the candidates
    new_position = state.robot_position + robot_velocity * dt
    return step_outcomes(state, workers, new_position, config, segments, equipment)


def _nearest(b: int, env, separation) -> torch.Tensor:
    """``[B, A, 1]``: the least of ``separation [P, A, 1]`` over the pairs of each env
    ``env [P]`` (inf for an env with none)."""
    a = separation.shape[1]
    out = torch.full((b, a), float("inf"), dtype=separation.dtype, device=separation.device)
    index = env[:, None].expand(-1, a)
    return out.scatter_reduce_(0, index, separation[..., 0], "amin")[..., None]


def _nearest_approach(state, robot_velocity, speed, dt, body_position, body_velocity,
                      body_radius, active, margin=None) -> torch.Tensor:  # fmt: skip
    """``[B, A, 1]``: each candidate's least closest approach along the step to the moving
    bodies ``[B, M, ...]`` less ``margin [B, M]`` (0 if None), over the bodies within the
    step's reach of that margin (``speed [B]``: the fastest candidate). A body farther
    off cannot come within its margin: each moves ``|v| dt`` at most."""
    position, radius = state.robot_position, state.robot_radius
    gap = torch.linalg.vector_norm(body_position - position[:, None], dim=-1)
    gap = gap - radius[:, None] - body_radius  # [B, M]
    reach = (speed[:, None] + torch.linalg.vector_norm(body_velocity, dim=-1)) * dt
    if margin is not None:
        reach = reach + margin
    env, slot = (active & (gap < reach + 1e-6)).nonzero(as_tuple=True)  # [P]
    at = lambda t: t[env, slot][:, None, None]  # [P, 1, 1, ...]
    separation = separation_along_step(position[env][:, None], robot_velocity[env],
                                       radius[env][:, None], at(body_position),
                                       at(body_velocity), at(body_radius), dt)  # fmt: skip
    if margin is not None:
        separation = separation - margin[env, slot][:, None, None]
    return _nearest(len(position), env, separation)


def zone_free(state: WorldState, robot_velocity, zones, config: CrowdConfig) -> torch.Tensor:
    """``[B, A]`` bool: the candidates ``robot_velocity [B, A, 2]`` whose step keeps out of
    every work zone (each worker's ``zones [3]`` by its type, each vehicle's
    ``equipment_zone``), by the metrics' rule (a closest approach along the step below the
    zone is a violation), or that reach the goal (a step that ends the episode counts no
    violation)."""
    dt = config.time_step
    speed = torch.linalg.vector_norm(robot_velocity, dim=-1).amax(-1)  # [B]
    zone = zones[state.worker_type]  # [B, N]; inactive slots are never measured
    clear = _nearest_approach(state, robot_velocity, speed, dt, state.position, state.velocity,
                              state.radius, state.active, zone)[..., 0] >= 0  # fmt: skip
    if vehicles.has_equipment(state):
        zone = torch.full_like(state.equipment_radius, config.equipment_zone)
        clear &= _nearest_approach(state, robot_velocity, speed, dt, state.equipment_position,
                                   state.equipment_velocity, state.equipment_radius,
                                   state.equipment_active, zone)[..., 0] >= 0  # fmt: skip
    wide = state.unsqueeze(1)  # [B, 1]: against the candidates
    return clear | reaches_goal(wide, wide.robot_position + robot_velocity * dt)


def outside_zones_where_possible(allowed: torch.Tensor, state: WorldState, robot_velocity,
                                 zones, config: CrowdConfig) -> torch.Tensor:  # fmt: skip
    """``[B, A]`` bool (``robot_action_mask_zones``): of the ``allowed [B, A]`` candidates,
    those that are :func:`zone_free`, in the envs where some is; elsewhere ``allowed``."""
    clear = allowed & zone_free(state, robot_velocity, zones, config)
    return torch.where(clear.any(-1, keepdim=True), clear, allowed)


def outside_zones_two_steps(allowed, state: WorldState, robot_velocity, robot_heading, actions,
                            zones, config: CrowdConfig, worker_velocity=None):  # fmt: skip
    """``[B, A]`` bool (``robot_action_mask_zone_steps=2``): of the ``allowed [B, A]``
    candidates, those that are :func:`zone_free` and after which some candidate of the next
    step is zone-free and collision-free too (or that reach the goal), in the envs where
    some is; elsewhere :func:`outside_zones_where_possible`. The second step reads the
    workers' coming commands ``worker_velocity [B, N, 2]`` (None: their current velocities)
    as :func:`safe_actions_two_steps` does: a zone can close round a robot in one step
    that no step-wise choice then leaves."""
    first = allowed & zone_free(state, robot_velocity, zones, config)  # [B, A]
    worker_velocity = state.velocity if worker_velocity is None else worker_velocity
    # Only where a zone is within two steps' reach can a zone-free first step leave no
    # zone-free second one (elsewhere standing still is).
    near = within_two_steps(state, robot_velocity, worker_velocity, config, zones)
    env, act = (first & near[:, None]).nonzero(as_tuple=True)  # [P]
    free = lambda s, v: zone_free(s, v, zones, config) & collision_free(s, v, config)
    onward = safe_after(state, env, act, robot_velocity, robot_heading, actions,
                        worker_velocity, config, free)  # fmt: skip
    wide = state.unsqueeze(1)
    goal = reaches_goal(wide, wide.robot_position + robot_velocity * config.time_step)
    both = first.clone()
    both[env, act] = onward | goal[env, act]
    one = torch.where(first.any(-1, keepdim=True), first, allowed)
    return torch.where(both.any(-1, keepdim=True), both, one)


def collision_free(state: WorldState, robot_velocity, config: CrowdConfig) -> torch.Tensor:
    """``[B, A]`` bool: the candidates of :func:`candidate_outcomes` that do not collide."""
    return ~candidate_outcomes(state, robot_velocity, config).collision


def safe_actions(state: WorldState, robot_velocity, config: CrowdConfig) -> torch.Tensor:
    """``[B, A]`` bool: :func:`collision_free`, and every candidate where none is.

    Exact: an allowed action never collides in the coming step, and a masked one always
    does (where some action is allowed)."""
    safe = collision_free(state, robot_velocity, config)
    return safe | ~safe.any(-1, keepdim=True)


def _after_one_step(state: WorldState, env, robot_velocity, robot_heading, worker_velocity,
                    config, walls=True) -> WorldState:  # fmt: skip
    """``[P]``: the state of env ``env [P]`` after the robot's step ``robot_velocity
    [P, 2]`` (new heading ``[P]``), the workers moved on ``worker_velocity [B, N, 2]``
    and keeping it, the vehicles on their current velocities; ``walls=False`` leaves the
    obstacles out (``[P, S]`` copies of them are most of the work at large ``P``)."""
    rows = (state if walls else replace(state, obstacles=None)).rows(env)
    dt, worker_velocity = config.time_step, worker_velocity[env]
    return replace(
        rows,
        robot_position=rows.robot_position + robot_velocity * dt,
        robot_velocity=robot_velocity,
        robot_heading=robot_heading,
        time=rows.time + dt,
        position=rows.position + worker_velocity * dt,
        velocity=worker_velocity,
        equipment_position=rows.equipment_position + rows.equipment_velocity * dt,
    )


def safe_actions_two_steps(
    state: WorldState,
    robot_velocity,
    robot_heading,
    actions,
    config: CrowdConfig,
    worker_velocity=None,
) -> torch.Tensor:
    """``[B, A]`` bool: the candidates that are :func:`collision_free` and after which
    some candidate of the next step is too (or that reach the goal). Where none is,
    :func:`safe_actions`.

    The first step is exact. The second reads the workers' velocities of the coming step
    (``worker_velocity``: they move on them and keep them); the vehicles keep theirs.

    Args:
        state: ``[B]``.
        robot_velocity, robot_heading: ``[B, A, 2]`` and ``[B, A]`` the candidates
            (:func:`~casn_marl.world.decoding.candidate_velocities`).
        actions: ``[A, 2]`` the discrete actions, decoded again from each next state.
        worker_velocity: ``[B, N, 2]`` the workers' commands of the coming step, or None
            for their current velocities (SARL's propagation of the others). With the
            human policy's commands of a crowd that ignores the robot, the workers' part
            of the second step is exact too.
    """
    outcome = candidate_outcomes(state, robot_velocity, config)
    first = ~outcome.collision  # [B, A]
    worker_velocity = state.velocity if worker_velocity is None else worker_velocity
    # Only the first step's safe candidates need a second (the others are masked), and
    # only in the envs where something is within two steps' reach (elsewhere every one
    # of them has a safe next step).
    near = within_two_steps(state, robot_velocity, worker_velocity, config)
    env, act = (first & near[:, None]).nonzero(as_tuple=True)  # [P]
    onward = safe_after(state, env, act, robot_velocity, robot_heading, actions,
                        worker_velocity, config)  # fmt: skip
    both = first.clone()
    both[env, act] = onward | outcome.success[env, act]  # at the goal: no second step
    either = torch.where(both.any(-1, keepdim=True), both, first)
    return either | ~either.any(-1, keepdim=True)


def safe_after(state, env, act, robot_velocity, robot_heading, actions, worker_velocity, config,
               free=None):  # fmt: skip
    """``[P]`` bool: whether some candidate is :func:`collision_free` (or ``free(state,
    robot_velocity) -> [P, A]`` bool, where given) after candidate ``act [P]`` of env
    ``env [P]`` (the state of :func:`_after_one_step`).

    Standing still (action 0) is tried first, alone; only the states where it collides
    try all ``A`` candidates (the same answer, at a fraction of the work). Standing still
    is tried without the walls: the robot stays at the end of its first step, which
    cleared every wall (that end is the first step's own ``p + v dt``, one of the points
    its closest approach is the least of)."""
    v, heading = robot_velocity[env, act], robot_heading[env, act]
    after = _after_one_step(state, env, v, heading, worker_velocity, config, walls=False)
    free = free or (lambda s, v: collision_free(s, v, config))
    stop, _ = candidate_velocities(after, actions[:1], config)  # [P, 1, 2]
    out = free(after, stop)[:, 0]
    rest = (~out).nonzero().squeeze(1)
    if len(rest):
        walls = None if state.obstacles is None else state.obstacles.rows(env[rest])
        after = replace(after.rows(rest), obstacles=walls)
        second_velocity, _ = candidate_velocities(after, actions, config)  # [R, A, 2]
        out[rest] = free(after, second_velocity).any(-1)
    return out


def within_two_steps(state: WorldState, robot_velocity, worker_velocity, config,
                     zones=None) -> torch.Tensor:  # fmt: skip
    """``[B]`` bool: envs with a worker or vehicle (with ``zones [3]``: a worker's zone by
    its type, a vehicle's ``equipment_zone``) within two steps' reach of the robot (each
    body on the faster of its two velocities). Elsewhere standing still is safe after any
    safe first step: the gap to a body shrinks by at most ``(|v_robot| + |v_body|) dt`` a
    step, and a still robot cannot reach a wall it has not hit."""
    dt = config.time_step
    position, radius = state.robot_position, state.robot_radius
    speed = torch.linalg.vector_norm(robot_velocity, dim=-1).amax(-1)[:, None]  # [B, 1]

    def near(body_position, body_radius, body_speed, active, margin):  # [B, M] -> [B]
        gap = torch.linalg.vector_norm(body_position - position[:, None], dim=-1)
        gap = gap - radius[:, None] - body_radius - margin
        return (active & (gap < 2 * (speed + body_speed) * dt + 1e-6)).any(-1)

    worker_speed = torch.maximum(*(torch.linalg.vector_norm(v, dim=-1)
                                   for v in (state.velocity, worker_velocity)))  # fmt: skip
    zone = 0.0 if zones is None else zones[state.worker_type]
    out = near(state.position, state.radius, worker_speed, state.active, zone)
    if vehicles.has_equipment(state):
        out |= near(state.equipment_position, state.equipment_radius,
                    torch.linalg.vector_norm(state.equipment_velocity, dim=-1),
                    state.equipment_active, 0.0 if zones is None else config.equipment_zone)  # fmt: skip
    return out


def needs_worker_commands(config: CrowdConfig) -> bool:
    """Whether :func:`robot_action_mask` reads the workers' coming commands: a second step
    (of the collision mask or of the zone shield) on ``robot_action_mask_prediction="policy"``."""
    second = config.robot_action_mask_steps == 2 or (
        config.robot_action_mask_zones and config.robot_action_mask_zone_steps == 2
    )
    return second and config.robot_action_mask_prediction == "policy"


def robot_action_mask(state: WorldState, robot_velocity, robot_heading, actions, zones,
                      config: CrowdConfig, worker_velocity=None) -> torch.Tensor:  # fmt: skip
    """``[B, A]`` bool: the robot's allowed candidates ``robot_velocity [B, A, 2]`` (headings
    ``[B, A]``, from ``actions [A, 2]``) by the config's keys: those whose next step ends in
    no collision (:func:`safe_actions`), or whose next two steps can
    (``robot_action_mask_steps=2``: :func:`safe_actions_two_steps`); under
    ``robot_action_mask_zones``, of those, the ones whose step keeps out of every zone
    where some does (:func:`outside_zones_where_possible`), or that also leave a zone-free
    step after it (``robot_action_mask_zone_steps=2``: :func:`outside_zones_two_steps`).
    ``worker_velocity [B, N, 2]``: the workers' coming commands where
    :func:`needs_worker_commands`, else None."""
    v, heading = robot_velocity, robot_heading
    if config.robot_action_mask_steps == 1:
        mask = safe_actions(state, v, config)
    else:
        mask = safe_actions_two_steps(state, v, heading, actions, config, worker_velocity)
    if not config.robot_action_mask_zones:
        return mask
    if config.robot_action_mask_zone_steps == 2:
        return outside_zones_two_steps(mask, state, v, heading, actions, zones, config,
                                       worker_velocity)  # fmt: skip
    return outside_zones_where_possible(mask, state, v, zones, config)
