"""The rules of the world: pure functions of a state, written once.

The step follows CrowdNav's ``CrowdSim.step``:

1. the workers' commands come from the human policy (or from explicit actions), capped
   by :func:`cap_worker_velocity`;
2. separations are the closest approach along the step, using the workers' *current*
   velocities and the robot's command (:func:`~casn_marl.geometry.separation_along_step`);
3. success is the robot's new position within its radius of the goal;
4. outcomes take precedence timeout > collision > success > violation (CrowdNav times
   out once ``time >= time_limit - timeout_margin``, i.e. at 24 s by default);
5. everyone moves; a worker that reached its goal keeps running its policy there.

Steps 2-5 are :func:`transition`, a function of a :class:`~casn_marl.world.WorldState`
with free leading dims: the world's step calls it with ``[B]``, and the SARL lookahead
(:mod:`casn_marl.algorithms.sarl`) with ``[B, A]`` over the 81 candidate actions. The
robot's and the workers' observations are :func:`observe_robot` and
:func:`observe_workers`.

Every function runs on the arrays it is given (:mod:`casn_marl.arrays`): torch tensors,
or numpy arrays with the same bits (:mod:`casn_marl.world.host`), except those marked
torch-only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

from ..arrays import TORCH, host_memo, namespace
from ..config import CrowdConfig
from ..geometry import separation_along_step
from ..metrics import step_metrics
from . import equipment as vehicles
from .decoding import candidate_velocities, decode_action
from .obstacles import (
    observe_obstacles,
    obstacle_separation,
)
from .state import WorldState
from .worker_rules import (
    WORKER_EVENT_KEYS,
    WorkerStep,
    worker_equipment_collision,
    worker_goal_reward,
    worker_info,
    worker_step,
)

__all__ = [
    "ROBOT_STATE_DIM",
    "WORKER_OWN_COLUMNS",
    "WORKER_OWN_DIM",
    "WORKER_OTHER_DIM",
    "read_worker_own",
    "worker_row_dim",
    "Tables",
    "Outcome",
    "CollisionSplit",
    "collision_split",
    "Transition",
    "step_separations",
    "step_outcomes",
    "robot_reward",
    "transition",
    "decode_action",
    "candidate_velocities",
    "world_step",
    "cap_worker_velocity",
    "worker_goal_reward",
    "advance_waypoints",
    "WorkerStep",
    "worker_info",
    "WORKER_EVENT_KEYS",
    "worker_equipment_collision",
    "worker_step",
    "observe_robot",
    "worker_observation_tables",
    "observe_workers",
]

#: The robot's own state: distance to goal, v_pref, heading, radius, vx, vy (goal frame).
ROBOT_STATE_DIM = 6
#: The columns of a worker's own row (``worker_observation()["own"]``), written by
#: :func:`observe_workers` and read back by :func:`read_worker_own`.
WORKER_OWN_COLUMNS = {
    "position": slice(0, 2),
    "velocity": slice(2, 4),
    "goal": slice(4, 6),
    "radius": slice(6, 7),
    "v_pref": slice(7, 8),
    "type_one_hot": slice(8, 11),
    "zone": slice(11, 12),
}
#: A worker's own state: px, py, vx, vy, gx, gy, radius, v_pref, type one-hot (3), zone.
WORKER_OWN_DIM = 12
#: What a worker sees of another agent: px, py, vx, vy, radius.
WORKER_OTHER_DIM = 5


def read_worker_own(own: torch.Tensor) -> dict[str, torch.Tensor]:
    """The fields of workers' own rows ``[..., 12]`` (:data:`WORKER_OWN_COLUMNS`):
    ``position, velocity, goal [..., 2]``, ``radius, v_pref, zone [...]`` and
    ``worker_type [...]`` int64 (from the one-hot)."""
    col = {k: own[..., c] for k, c in WORKER_OWN_COLUMNS.items()}
    for k in ("radius", "v_pref", "zone"):
        col[k] = col[k][..., 0]
    col["worker_type"] = col.pop("type_one_hot").argmax(-1)
    return col


def worker_row_dim(observe_worker_type: bool) -> int:
    """Columns of the robot's per-worker rows: px, py, vx, vy, r, distance, r + r_h,
    and, when the type is observed, its one-hot (3) and zone radius."""
    return 7 + (4 if observe_worker_type else 0)


class Outcome(NamedTuple):
    """A step's outcome, each ``[...]`` bool, mutually exclusive (CrowdNav's precedence
    timeout > collision > success)."""

    timeout: torch.Tensor
    collision: torch.Tensor
    success: torch.Tensor


class CollisionSplit(NamedTuple):
    """What a step's collision hit, each ``[...]`` bool (False on a timeout); the step's
    ``collision`` is their OR. Keys ``collision_<name>`` of the infos and episodes."""

    worker: torch.Tensor
    equipment: torch.Tensor
    obstacle: torch.Tensor


def collision_split(
    separation, obstacle_separation, outcome: Outcome, equipment=None
) -> CollisionSplit:
    """The :class:`CollisionSplit` of a step: a worker (``separation [..., N]``), a vehicle
    (``equipment [..., Q]``, or None) or an obstacle segment (``obstacle_separation
    [..., S]``, or None) closer than contact."""
    xp = namespace(separation)
    worker = xp.any(separation < 0, -1) & outcome.collision
    if obstacle_separation is None:
        obstacle = xp.zeros_like(worker)
    else:
        obstacle = xp.any(obstacle_separation < 0, -1) & outcome.collision
    vehicle = xp.zeros_like(worker) if equipment is None else xp.any(equipment < 0, -1)
    return CollisionSplit(worker, vehicle & outcome.collision, obstacle)


def step_outcomes(
    state: WorldState,
    separation,
    new_robot_position,
    config: CrowdConfig,
    obstacle_separation=None,
    equipment=None,
) -> Outcome:
    """CrowdNav's outcome of a step, with its precedence timeout > collision > success.

    CrowdNav times out once ``time >= time_limit - timeout_margin``.

    Args:
        state: the state before the step (its time, robot goal and radius).
        separation: ``[..., N]`` separations along the step (inf for inactive slots).
        new_robot_position: ``[..., 2]``.
        config: time limit and CrowdNav's timeout margin.
        obstacle_separation: ``[..., S]`` the robot's separations from the obstacle
            segments along the step (:func:`~casn_marl.world.obstacles.obstacle_separation`),
            or None without obstacles.
        equipment: ``[..., Q]`` the robot's separations from the moving equipment (a
            collision too), or None without.

    Returns:
        An :class:`Outcome`, each entry with the broadcast leading dims ``[...]``.
    """
    xp = namespace(separation)
    timeout = state.time >= config.time_limit - config.timeout_margin - 1e-6
    collision = xp.any(separation < 0, -1) & ~timeout
    for other in (obstacle_separation, equipment):  # an obstacle or vehicle hit is one too
        if other is not None:
            collision = collision | (xp.any(other < 0, -1) & ~timeout)
    timeout = xp.expand(timeout, collision.shape)
    at_goal = reaches_goal(state, new_robot_position)
    return Outcome(timeout, collision, at_goal & ~timeout & ~collision)


def reaches_goal(state: WorldState, new_robot_position):
    """``[...]`` bool: the robot at ``new_robot_position [..., 2]`` is within its radius of
    its goal (CrowdNav's success, before the other outcomes take precedence)."""
    return (
        namespace(new_robot_position).norm(new_robot_position - state.robot_goal)
        < state.robot_radius
    )


def robot_reward(
    state: WorldState,
    separation,
    outcome: Outcome,
    config: CrowdConfig,
    reward_zones,
    discomfort_factor,
    equipment=None,
    new_robot_position=None,
) -> torch.Tensor:
    """Eq. 4 of the paper, with CrowdNav's precedence; the one reward implementation.

    +``success_reward`` on success, ``collision_penalty`` on collision, 0 on timeout, else
    ``f_type * (d_min - zone) * time_step`` over the violated workers, aggregated by
    ``config.aggregation`` ("worst": the most negative one; "sum"). With
    ``config.robot_progress_weight`` w > 0, those steps also get ``w * (|g - p| - |g - p'|)``,
    the metres the step gained toward the goal (CrowdNav++'s potential reward); with
    ``config.robot_progress_outside_zones`` a gain is paid only on a step that violates no
    zone (a worker's or a vehicle's), and a loss on every step.

    Args:
        state: the state before the step (its worker types and active slots).
        separation: ``[..., N]`` separations (e.g. ``[B, A, N]`` for the 81 candidate
            actions of a lookahead).
        outcome: the step's :class:`Outcome`, ``[...]``.
        config: the :class:`~casn_marl.config.CrowdConfig`.
        reward_zones: ``[3]`` zone per type used by the reward (per-type, or uniform).
        discomfort_factor: ``[3]`` f per type.
        equipment: ``[..., Q]`` separations to the vehicles, or None: each vehicle's zone
            is one more term (:func:`~casn_marl.world.equipment.equipment_penalty`).
        new_robot_position: ``[..., 2]`` the robot after the step (needed only with a
            progress weight).

    Returns:
        ``[...]`` rewards.
    """
    xp = namespace(separation)
    zone = reward_zones[state.worker_type]
    factor = discomfort_factor[state.worker_type]
    violated = state.active & (separation < zone)
    penalty = xp.where(violated, factor * (separation - zone) * config.time_step, 0.0)
    if equipment is not None:
        penalty = xp.cat([penalty, vehicles.equipment_penalty(state, equipment, config)], -1)
    if penalty.shape[-1] == 0:
        discomfort = xp.sum(penalty, -1)
    elif config.aggregation == "worst":
        discomfort = xp.amin(penalty, -1)
    else:
        discomfort = xp.sum(penalty, -1)
    if config.robot_progress_weight:  # skipped at 0: the paper's reward keeps its bits
        goal = state.robot_goal
        gained = xp.norm(goal - state.robot_position) - xp.norm(goal - new_robot_position)
        if config.robot_progress_outside_zones:
            # A gain inside a zone is not paid, a loss still is: the paid sum stays at most
            # the distance closed, so no loop in and out of a zone earns anything.
            inside = xp.any(penalty < 0, -1)
            gained = xp.where(inside & (gained > 0), 0.0, gained)
        discomfort = discomfort + config.robot_progress_weight * gained
    reward = xp.where(outcome.success, config.success_reward, discomfort)
    reward = xp.where(outcome.collision, config.collision_penalty, reward)
    return xp.where(outcome.timeout, 0.0, reward)


@dataclass(frozen=True, slots=True)
class Transition:
    """What :func:`transition` returns; leading dims ``[...]`` as its inputs broadcast.

    Attributes:
        separation: ``[..., N]`` closest approach along the step (inf when inactive).
        outcome: the step's :class:`Outcome`.
        reward: ``[...]`` the robot's reward (eq. 4).
        next: the :class:`WorldState` after the step (workers' goals, radii, types and
            slots unchanged).
        collisions: the :class:`CollisionSplit` of the outcome's collision.
        obstacle_separation: ``[..., S]`` the robot's from the obstacle segments
            (:func:`~casn_marl.world.obstacles.obstacle_separation`), None without.
        equipment_separation: ``[..., Q]`` the closest approach to each vehicle along the
            step (inf when inactive), or None in a world without equipment.
    """

    separation: torch.Tensor
    outcome: Outcome
    reward: torch.Tensor
    next: WorldState
    collisions: CollisionSplit
    obstacle_separation: torch.Tensor | None = None
    equipment_separation: torch.Tensor | None = None


def step_separations(state: WorldState, robot_velocity, dt: float) -> tuple:
    """The robot's closest approaches along a step of ``robot_velocity`` ``[..., 2]``:
    ``(workers [..., N] (inf when inactive), obstacle segments [..., S] or None,
    vehicles [..., Q] or None)``, with everyone else on their current velocities
    (CrowdNav's ``CrowdSim.step``). What :func:`transition` and the safe actions
    (:mod:`casn_marl.world.safety`) decide a collision from."""
    separation = separation_along_step(
        state.robot_position,
        robot_velocity,
        state.robot_radius,
        state.position,
        state.velocity,
        state.radius,
        dt,
    )
    separation = namespace(separation).where(state.active, separation, float("inf"))
    obstacle_sep = None
    if state.obstacles is not None:  # the world's obstacles (none in the open world)
        obstacle_sep = obstacle_separation(
            state.robot_position, robot_velocity, state.robot_radius, state.obstacles, dt
        )
    equipment = vehicles.equipment_separation(state, robot_velocity, dt)  # None without
    return separation, obstacle_sep, equipment


def transition(
    state: WorldState,
    robot_velocity,
    robot_heading,
    worker_velocity,
    config: CrowdConfig,
    reward_zones,
    discomfort_factor,
) -> Transition:
    """One step of the world from ``state``: the one transition that :meth:`CrowdWorld.step <casn_marl.world.CrowdWorld.step>`
    (leading dims ``[B]``) and the SARL lookahead (``[B, A]`` over candidate actions) share,
    as CrowdNav's lookahead is its ``step`` with ``update=False``.

    Follows CrowdNav's ``CrowdSim.step``: separations are the closest approach along the
    step, with the workers' *current* velocities and the robot's command
    (:func:`~casn_marl.geometry.separation_along_step`); success is the robot's new
    position within its radius of the goal; then everyone moves.

    Args:
        state: the state before the step.
        robot_velocity: ``[..., 2]`` the robot's command (world frame).
        robot_heading: ``[...]`` its heading after the step.
        worker_velocity: ``[..., N, 2]`` the workers' commands, already capped
            (:func:`cap_worker_velocity`).
        config: the :class:`~casn_marl.config.CrowdConfig`.
        reward_zones, discomfort_factor: ``[3]`` each, see :func:`robot_reward`.

    Returns:
        A :class:`Transition`.
    """
    dt = config.time_step
    separation, obstacle_sep, equipment = step_separations(state, robot_velocity, dt)
    new_robot_position = state.robot_position + robot_velocity * dt
    outcome = step_outcomes(state, separation, new_robot_position, config, obstacle_sep, equipment)
    reward = robot_reward(
        state, separation, outcome, config, reward_zones, discomfort_factor, equipment,
        new_robot_position,
    )  # fmt: skip
    # Built field by field: dataclasses.replace costs several times as much, every step.
    next_state = WorldState(
        robot_position=new_robot_position,
        robot_velocity=robot_velocity,
        robot_goal=state.robot_goal,
        robot_heading=robot_heading,
        robot_radius=state.robot_radius,
        robot_v_pref=state.robot_v_pref,
        position=state.position + worker_velocity * dt,
        velocity=worker_velocity,
        goal=state.goal,
        radius=state.radius,
        v_pref=state.v_pref,
        worker_type=state.worker_type,
        active=state.active,
        time=state.time + dt,
        **vehicles.equipment_moved(state, dt),
        obstacles=state.obstacles,
    )
    collisions = collision_split(separation, obstacle_sep, outcome, equipment)
    return Transition(separation, outcome, reward, next_state, collisions, obstacle_sep, equipment)


def observe_robot(state: WorldState, zones, config: CrowdConfig) -> dict[str, torch.Tensor]:
    """The robot's observation in its goal frame, as CrowdNav's ``rotate()``.

    Args:
        state: leading dims ``[...]`` (``[B]`` for the world, ``[B, A]`` for a lookahead
            over candidate actions: robot fields ``[B, A]``, workers ``[B, 1]``).
        zones: ``[3]`` zone radius per type.
        config: decides the heading column (unicycle only) and the type columns.

    Returns:
        ``robot_state [..., 6]``: distance to goal, v_pref, heading (unicycle, else 0),
        radius, vx, vy; ``workers [..., N, k]``: relative px, py, vx, vy, radius, distance,
        radius sum, then (``observe_worker_type``) type one-hot and zone, zero rows for
        inactive slots; ``worker_mask [..., N]`` bool. In a world with obstacles
        (``state.obstacles``) also ``obstacles [..., K, k]`` + ``obstacle_mask [..., K]``
        (the K nearest segments as rows of the same columns) and/or ``lidar [..., L]``,
        per ``config.robot_obstacle_view`` (:mod:`casn_marl.world.obstacles`).
    """
    xp = namespace(state.position)
    robot_position, robot_radius = state.robot_position, state.robot_radius
    position, velocity, radius = state.position, state.velocity, state.radius
    to_goal = state.robot_goal - robot_position
    rot = xp.atan2(to_goal[..., 1], to_goal[..., 0])
    c, s = xp.cos(rot), xp.sin(rot)
    rv = state.robot_velocity
    theta = state.robot_heading - rot if config.kinematics == "unicycle" else xp.zeros_like(rot)
    robot_state = xp.stack(
        [
            xp.norm(to_goal),
            xp.expand(state.robot_v_pref, rot.shape),
            theta,
            xp.expand(robot_radius, rot.shape),
            rv[..., 0] * c + rv[..., 1] * s,
            rv[..., 1] * c - rv[..., 0] * s,
        ],
        -1,
    )
    # Relative positions and velocities rotated together: one pass per operation.
    cc, ss = c[..., None, None], s[..., None, None]
    rel = position - robot_position[..., None, :]
    pv = xp.stack(xp.broadcast(rel, velocity), -2)  # [..., N, 2, 2]
    x, y = pv[..., 0], pv[..., 1]  # [..., N, 2]: (position, velocity)
    rotated = xp.stack([x * cc + y * ss, y * cc - x * ss], -1)
    rotated = rotated.reshape(*rotated.shape[:-2], 4)  # px, py, vx, vy
    # Broadcast with velocity's leading dims too: every column then expands to ``lead``.
    *rest, vel = xp.broadcast(
        radius, xp.norm(rel), radius + robot_radius[..., None], velocity[..., 0]
    )
    lead = tuple(vel.shape)
    columns = [rotated, xp.stack(rest, -1)]  # px, py, vx, vy | r, distance, r + r_h
    if config.observe_worker_type:
        # One-hot type and zone, as rows of a [3, 4] table.
        columns.append(_type_table(zones)[state.worker_type])
    workers = xp.cat([xp.expand(col, (*lead, col.shape[-1])) for col in columns], -1)
    mask = xp.expand(state.active, workers.shape[:-1])
    workers = xp.where(mask[..., None], workers, 0.0)
    out = {"robot_state": robot_state, "workers": workers, "worker_mask": xp.copy(mask)}
    if state.obstacles is not None:  # a site: the obstacles, in the same frame
        k = worker_row_dim(config.observe_worker_type)
        out.update(observe_obstacles(state, rot, c, s, config, k))
    if vehicles.has_equipment(state):  # a site with vehicles: their rows, in the same frame
        out.update(vehicles.observe_equipment(state, config, c, s))
    return out


def _type_table(zones):
    """``[3, 4]``: each type's one-hot row and its zone radius (kept per zone values on
    the host, where building it costs more than the lookup)."""
    xp = namespace(zones)
    build = lambda: xp.cat([xp.eye(3, zones), zones[:, None]], 1)
    if xp is TORCH:
        return build()
    return host_memo(("type_table", zones.dtype.char, zones.tobytes()), build)


class Tables(NamedTuple):
    """The constant tables the rules read, as tensors or numpy arrays.

    Attributes:
        actions: ``[81, 2]`` CrowdNav's discrete actions (:func:`~casn_marl.actions.action_table`).
        reward_zones: ``[3]`` metres, the zone per type the reward uses (per type, or uniform).
        discomfort_factor: ``[3]`` f per type.
        zones: ``[3]`` metres, each type's work-zone radius (Table 1).
    """

    actions: torch.Tensor
    reward_zones: torch.Tensor
    discomfort_factor: torch.Tensor
    zones: torch.Tensor


def world_step(
    state: WorldState, robot_action, worker_velocity, tables: Tables, config: CrowdConfig
) -> tuple[Transition, dict]:
    """One step of every env of ``state`` ``[B]``: the robot's action decoded, the
    :func:`transition`, and the step's metrics (:func:`~casn_marl.metrics.step_metrics`).

    Args:
        state: the state before the step.
        robot_action: ``[B]`` discrete indices or ``[B, 2]`` continuous commands.
        worker_velocity: ``[B, N, 2]`` the workers' capped commands.
        tables: the :class:`Tables`.
        config: the world's config.

    Returns:
        ``(transition, metrics)``; neither is masked by which envs are live.
    """
    v_robot, heading = decode_action(robot_action, state, tables.actions, config)
    step = transition(
        state,
        v_robot,
        heading,
        worker_velocity,
        config,
        tables.reward_zones,
        tables.discomfort_factor,
    )
    timeout, collision, success = step.outcome
    metrics = step_metrics(
        step.separation, state.worker_type, state.active, tables.zones, collision, success, timeout
    )
    metrics.update(vehicles.equipment_metrics(step, state.equipment_active, config))
    return step, metrics


def cap_worker_velocity(v, v_pref, static, active) -> torch.Tensor:
    """Cap worker commands ``[..., N, 2]`` (m/s) at ``v_pref [..., N]``; static and
    inactive workers get 0 (torch-only). The one velocity cap of the live step and the
    crowd bank."""
    speed = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    cap = v_pref[..., None]
    v = torch.where(speed > cap, v * cap / speed.clamp_min(1e-12), v)
    still = (static | ~active)[..., None]
    return torch.where(still, torch.zeros_like(v), v)


def advance_waypoints(position, radius, goal, waypoints, count, index, loop, live):
    """The workers' plans after a step: the one goal switch.

    A worker with a plan (``count > 0``) that is at its goal (within its radius, the rule
    of :func:`worker_goal_reward`) takes the plan's next point as its goal; at the last
    point a looped plan starts again, and a one-way plan stays there.

    Args:
        position: ``[B, N, 2]`` the workers' positions after the step.
        radius: ``[B, N]``; goal ``[B, N, 2]`` the goals of the step.
        waypoints: ``[B, N, W, 2]`` the plans; count ``[B, N]`` int64 their lengths;
            index ``[B, N]`` int64 the point each worker walks to; loop ``[B, N]`` bool.
        live: ``[B]`` bool, the envs that stepped (the others keep their plans).

    Returns:
        ``(goal [B, N, 2], index [B, N], final [B, N], moved [B, N])``: the goals and
        indices of the next step, whether being at the goal of this step ends the worker's
        trip (no plan, or the last point of a one-way plan: a looped plan never ends), and
        who took a new goal.
    """
    xp = namespace(position)
    has = count > 0
    last = index >= count - 1
    final = ~has | (last & ~loop)
    at_goal = xp.norm(position - goal) < radius
    moved = at_goal & has & ~final & live[:, None]
    index = xp.where(moved, xp.where(last, 0, index + 1), index)
    pick = xp.clip(index, 0, max(waypoints.shape[2] - 1, 0))[..., None, None]
    ahead = xp.take_along(waypoints, pick, 2)[..., 0, :]
    return xp.where(moved[..., None], ahead, goal), index, final, moved


def worker_observation_tables(state: WorldState, zones, humans_see_robot: bool) -> tuple:
    """What :func:`observe_workers` reads that stays fixed between the workers' goal
    switches: the own columns after velocity ``[B, N, 8]`` (:data:`WORKER_OWN_COLUMNS`
    from ``goal`` on) and the mask of what each worker sees ``[B, N, N + 1]``."""
    xp = namespace(state.radius)
    n = state.active.shape[1]
    one_hot = xp.like_float(xp.one_hot(state.worker_type, 3), state.radius)
    own_fixed = xp.cat(
        [
            state.goal,
            state.radius[..., None],
            state.v_pref[..., None],
            one_hot,
            zones[state.worker_type][..., None],
        ],
        -1,
    )
    robot = xp.zeros_like(state.active[:, :1]) | humans_see_robot
    seen = xp.cat([state.active, robot], 1)  # [B, N + 1]: the slots, then the robot
    not_self = xp.eye(n + 1, state.radius)[:n] < 0.5  # [N, N + 1]
    mask = seen[:, None, :] & not_self & state.active[..., None]
    return own_fixed, mask


def observe_workers(state: WorldState, own_fixed, mask) -> dict:
    """Each worker's own full state and what it sees of the others.

    Args:
        state: ``[B]`` leading dims.
        own_fixed, mask: :func:`worker_observation_tables` of that state.

    Returns:
        ``own [B, N, 12]``: px, py, vx, vy, gx, gy, radius, v_pref, type one-hot, zone;
        ``others [B, N, N + 1, 5]``: px, py, vx, vy, radius of every worker slot and,
        last, the robot; ``others_mask [B, N, N + 1]``: active others (never itself),
        the robot only when ``humans_see_robot``.
    """
    xp = namespace(state.position)
    position, velocity = state.position, state.velocity
    own = xp.cat([position, velocity, own_fixed], -1)
    robot = [state.robot_position, state.robot_velocity, state.robot_radius[:, None]]
    agents = xp.cat(
        [xp.cat([position, velocity, state.radius[..., None]], -1), xp.cat(robot, -1)[:, None]],
        1,
    )  # [B, N + 1, 5]
    others = xp.where(mask[..., None], agents[:, None], 0.0)  # [B, N, N + 1, 5]
    return {"own": own, "others": others, "others_mask": xp.copy(mask)}
