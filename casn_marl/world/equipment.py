"""Moving equipment: scripted vehicles on closed waypoint loops that yield to no one.

A layout's ``[[equipment]]`` tables (:class:`~casn_marl.layouts.Equipment`) give each
vehicle a radius, a speed and a loop. A world of ``Q`` equipment slots (the most vehicles
its layout has; 0 for ``open``, whose world is then unchanged) keeps, per env, the loop of
each vehicle as padded segments and its phase, written at reset from that reset's config
(:func:`place_equipment`). A vehicle's position is a pure function of the env's seed (its
phase) and the time (:func:`equipment_motion`): the crowd and the robot never move it.

The rules here are the equipment's side of the step, called from
:mod:`casn_marl.world.rules`: the robot's separation to each vehicle along the step
(:func:`equipment_separation`, the rule of the workers), the zone penalty of eq. 4
(:func:`equipment_penalty`, zone ``config.equipment_zone``, factor
``config.equipment_discomfort_factor``), the step's metrics (:func:`equipment_metrics`)
and the robot's rows of the vehicles (:func:`observe_equipment`). They and the motion
(:func:`route_motion`) run on torch tensors or numpy arrays (:mod:`casn_marl.arrays`);
the reset is torch-only.
"""

from __future__ import annotations

from dataclasses import fields
from typing import NamedTuple

import torch

from ..arrays import namespace
from ..geometry import separation_along_step
from ..rng import uniform
from .state import EQUIPMENT_STATE_KEYS

__all__ = [
    "EQUIPMENT_INFO_KEYS",
    "EquipmentTensors",
    "equipment_slots",
    "equipment_tensors",
    "equipment_phase",
    "equipment_routes",
    "place_equipment",
    "advance_equipment",
    "equipment_motion",
    "ROUTE_FIELDS",
    "has_routes",
    "route_motion",
    "equipment_separation",
    "equipment_moved",
    "equipment_penalty",
    "equipment_metrics",
    "observe_equipment",
]

#: The per-step info entries of the equipment's zone, each ``[B]``: whether the step
#: violated a vehicle's zone, and the smallest separation to a vehicle on such a step
#: (else 0). A hit is ``collision_equipment``, of the collision split
#: (:func:`~casn_marl.world.rules.collision_split`).
EQUIPMENT_INFO_KEYS = ("violation_equipment", "violation_separation_equipment")

# The counter stream of the per-seed phases (casn_marl.rng; the layout streams are 11, 12).
_S_EQUIPMENT = 21


class EquipmentTensors(NamedTuple):
    """A layout's vehicles as tensors, ``Q`` vehicles, routes padded to ``L`` legs.

    Attributes:
        radius, speed: ``[Q]`` m, m/s.
        start_offset: ``[Q]`` m along the loop at time 0; random_start: ``[Q]`` bool.
        loop: ``[Q]`` each loop's length (m).
        leg_start: ``[Q, L, 2]`` each leg's first point; leg: ``[Q, L, 2]`` its vector.
        leg_arc: ``[Q, L]`` metres along the loop where each leg starts (inf past the
            vehicle's legs).
    """

    radius: torch.Tensor
    speed: torch.Tensor
    start_offset: torch.Tensor
    random_start: torch.Tensor
    loop: torch.Tensor
    leg_start: torch.Tensor
    leg: torch.Tensor
    leg_arc: torch.Tensor


def _layout(config):
    if config.layout == "open":
        return None
    from ..layouts import load_layout  # late: the layouts read TOML files

    return load_layout(config.layout)


def equipment_slots(config, layouts=()) -> tuple[int, int]:
    """``(Q, L)``: the most vehicles of ``config``'s layout and of ``layouts`` (names or
    paths a reset may bring), and their most route legs (0, 0 without equipment)."""
    from ..layouts import load_layout  # late: the layouts read TOML files

    vehicles = [() if name == "open" else load_layout(name).equipment
                for name in (config.layout, *layouts)]  # fmt: skip
    q = max(len(v) for v in vehicles)
    legs = max([len(e.route) for v in vehicles for e in v] + [0])
    return (q, legs) if q else (0, 0)


def equipment_tensors(config, dtype, device) -> EquipmentTensors:
    """The vehicles of ``config``'s layout (:class:`EquipmentTensors`), built once per
    layout, dtype and device (do not modify them)."""
    layout = _layout(config)
    vehicles = () if layout is None else layout.equipment
    cache = {} if layout is None else layout._cache
    key = ("equipment", dtype, str(device))
    if key not in cache:
        cache[key] = _build(vehicles, dtype, device)
    return cache[key]


def _build(vehicles, dtype, device) -> EquipmentTensors:
    q = len(vehicles)
    w = max([len(e.route) for e in vehicles] + [0])
    f64 = dict(dtype=torch.float64)
    leg_start = torch.zeros(q, w, 2, **f64)
    leg = torch.zeros(q, w, 2, **f64)
    leg_arc = torch.full((q, w), torch.inf, **f64)
    for i, e in enumerate(vehicles):
        points = torch.tensor(e.route, **f64)
        step = points.roll(-1, 0) - points
        n = points.shape[0]
        leg_start[i, :n], leg[i, :n] = points, step
        lengths = torch.linalg.vector_norm(step, dim=-1)
        leg_arc[i, :n] = torch.cat([lengths.new_zeros(1), lengths.cumsum(0)[:-1]])
    like = dict(dtype=dtype, device=device)
    col = lambda name: torch.tensor([float(getattr(e, name)) for e in vehicles], **like)
    return EquipmentTensors(
        radius=col("radius"),
        speed=col("speed"),
        start_offset=col("start_offset"),
        random_start=torch.tensor(
            [e.random_start for e in vehicles], dtype=torch.bool, device=device
        ),
        loop=torch.tensor([e.loop_length for e in vehicles], **like),
        leg_start=leg_start.to(**like),
        leg=leg.to(**like),
        leg_arc=leg_arc.to(**like),
    )


def equipment_phase(t: EquipmentTensors, seeds: torch.Tensor) -> torch.Tensor:
    """``[E, Q]`` each vehicle's metres along its loop at time 0 in the episodes of
    ``seeds [E]``: its ``start_offset``, plus (``random_start``) a uniform draw in
    ``[0, loop)`` that depends only on the seed and the vehicle's index."""
    q = t.loop.shape[0]
    u = uniform(
        seeds.to(torch.int64)[:, None], _S_EQUIPMENT, torch.arange(q, device=seeds.device)[None],
        dtype=torch.float64,
    )  # fmt: skip
    loop = t.loop.double()
    phase = t.start_offset.double() + torch.where(t.random_start, u * loop, 0.0)
    return torch.remainder(phase, loop).to(t.loop.dtype)


def equipment_routes(config, seeds: torch.Tensor, slots: tuple[int, int], dtype, device) -> dict:
    """The route fields (``equipment_active, _radius, _speed, _loop, _phase, _leg_start,
    _leg, _leg_arc``) of ``config``'s vehicles in the episodes of ``seeds [E]``, in
    ``slots = (Q, L)`` padded slots (past the layout's vehicles: inactive, loop 1): what
    :func:`place_equipment` writes, and what the crowd bank drives its vehicles by."""
    t = equipment_tensors(config, dtype, device)
    q, w = t.leg_arc.shape
    e = seeds.shape[0]
    f = dict(dtype=dtype, device=device)
    routes = {
        "equipment_active": torch.zeros(e, slots[0], dtype=torch.bool, device=device),
        "equipment_radius": torch.zeros(e, slots[0], **f),
        "equipment_speed": torch.zeros(e, slots[0], **f),
        "equipment_loop": torch.ones(e, slots[0], **f),  # inactive slots: any positive loop
        "equipment_phase": torch.zeros(e, slots[0], **f),
        "equipment_leg_start": torch.zeros(e, *slots, 2, **f),
        "equipment_leg": torch.zeros(e, *slots, 2, **f),
        "equipment_leg_arc": torch.full((e, *slots), torch.inf, **f),
    }
    if q:
        routes["equipment_active"][:, :q] = True
        routes["equipment_radius"][:, :q] = t.radius
        routes["equipment_speed"][:, :q] = t.speed
        routes["equipment_loop"][:, :q] = t.loop
        routes["equipment_phase"][:, :q] = equipment_phase(t, seeds)
        routes["equipment_leg_start"][:, :q, :w] = t.leg_start
        routes["equipment_leg"][:, :q, :w] = t.leg
        routes["equipment_leg_arc"][:, :q, :w] = t.leg_arc
    return routes


def place_equipment(world, env_ids: torch.Tensor, seeds: torch.Tensor, config) -> None:
    """Write the vehicles of ``config``'s layout into the envs ``env_ids [E]`` of
    ``world`` (at time 0, phases by ``seeds [E]``); slots past them are inactive.

    A layout with more vehicles (or longer routes) than the world has slots widens every
    env's equipment fields (the others' spare slots inactive): the robot's observation
    then gains rows, so views, whose specs are fixed, give the world every layout at
    construction (``CrowdWorld(layouts=...)``).
    """
    q, w = equipment_tensors(config, world.dtype, world.device).leg_arc.shape
    q_max, w_max = world.equipment_leg_arc.shape[1:]
    if q > q_max or w > w_max:
        _widen(world, max(q, q_max), max(w, w_max))
    slots = tuple(world.equipment_leg_arc.shape[1:])
    world.episodes.equipment = slots[0] > 0  # with slots, its episodes give the zone's sums
    if slots[0] == 0:
        return
    routes = equipment_routes(config, seeds, slots, world.dtype, world.device)
    for name, value in routes.items():
        getattr(world, name)[env_ids] = value
    position, velocity = equipment_motion(world, world.time[env_ids], env_ids)
    world.equipment_position[env_ids] = position
    world.equipment_velocity[env_ids] = velocity


def without_absent(world, entries: dict, keys) -> dict:
    """``entries`` (a ``state_dict`` or a step's episode entries) without the equipment's
    ``keys`` in a world without equipment slots, whose entries keep their older set."""
    if world.equipment_radius.shape[1] == 0:
        for k in keys:
            entries.pop(k, None)
    return entries


def with_absent(world, state, owners):
    """``state`` (a ``state_dict`` being loaded) with the equipment's entries that one
    saved before the equipment lacks, at zeros, in a world without equipment slots;
    ``owners``: ``(key, name, owner)`` of every entry."""
    if world.equipment_radius.shape[1]:
        return state
    missing = {
        key: torch.zeros_like(getattr(owner, name))
        for key, name, owner in owners
        if key in EQUIPMENT_STATE_KEYS and key not in state
    }
    return {**state, **missing} if missing else state


def _widen(world, q: int, legs: int) -> None:
    """Give ``world`` ``q`` equipment slots of ``legs`` route legs, keeping what it holds."""
    from .state import CrowdWorldState

    sizes = {"Q": q, "L": legs}
    for f in fields(CrowdWorldState):
        if not f.name.startswith("equipment_"):
            continue
        old = getattr(world, f.name)
        shape = (old.shape[0], *(sizes.get(d, d) for d in f.metadata["shape"]))
        new = torch.full(shape, f.metadata["fill"], dtype=old.dtype, device=old.device)
        new[tuple(slice(0, n) for n in old.shape)] = old
        setattr(world, f.name, new)


#: The world's route fields a vehicle's motion reads, in :func:`route_motion`'s order.
ROUTE_FIELDS = (
    "equipment_speed",
    "equipment_loop",
    "equipment_phase",
    "equipment_active",
    "equipment_leg_start",
    "equipment_leg",
    "equipment_leg_arc",
)


def has_routes(world) -> bool:
    """Whether ``world``'s vehicles move on routes (equipment slots and route legs)."""
    return 0 < world.equipment_leg_arc.shape[1] == world.equipment_radius.shape[1]


def advance_equipment(world) -> None:
    """Write ``world``'s vehicles at their point of the loop at its ``time`` (after a
    step; nothing without routes: vehicles set by hand stand where they were put)."""
    if has_routes(world):
        world.equipment_position, world.equipment_velocity = equipment_motion(world, world.time)


def _point(leg_start, leg, leg_arc, arc):
    """``[..., Q, 2]`` the point ``arc [..., Q]`` metres along each loop of legs
    ``leg_start, leg [..., Q, L, 2]`` starting ``leg_arc [..., Q, L]`` metres along it."""
    xp = namespace(arc)
    k = xp.clamp_min((leg_arc <= arc[..., None]).sum(-1) - 1, 0)  # [..., Q]: the leg it is on
    start = xp.take_along(leg_start, k[..., None, None], -2)[..., 0, :]
    leg = xp.take_along(leg, k[..., None, None], -2)[..., 0, :]
    length = xp.norm(leg)
    along = arc - xp.take_along(leg_arc, k[..., None], -1)[..., 0]
    s = xp.clip(along / xp.clamp_min(length, 1e-12), 0.0, 1.0)
    return start + s[..., None] * leg


def route_motion(speed, loop, phase, active, leg_start, leg, leg_arc, time, dt: float):
    """``(position, velocity)`` ``[E, Q, 2]`` of vehicles on their routes (the
    :data:`ROUTE_FIELDS`, ``[E, Q, ...]``) at ``time [E]`` seconds (see
    :func:`equipment_motion`); torch tensors or numpy arrays (:mod:`casn_marl.arrays`)."""
    xp = namespace(speed)
    # The points now and a step later, in one pass: [E, 2, Q].
    times = xp.stack([time, time + dt], -1)[..., None]
    arc = xp.remainder(phase[:, None] + speed[:, None] * times, loop[:, None])
    at = _point(leg_start[:, None], leg[:, None], leg_arc[:, None], arc)
    now, nxt = at[:, 0], at[:, 1]
    keep = active[..., None]
    return xp.where(keep, now, 0.0), xp.where(keep, (nxt - now) / dt, 0.0)


def equipment_motion(world, time, env_ids=None) -> tuple:
    """``(position, velocity)`` ``[E, Q, 2]`` of the vehicles of the envs ``env_ids``
    (default: all) at ``time [E]`` seconds (:func:`route_motion` on ``world``'s fields).

    The position is the point ``phase + speed * time`` metres along the loop (modulo
    its length): a pure function of the seed and the time. The velocity is the chord of
    the coming step, ``(p(time + dt) - p(time)) / dt``, so that a vehicle moves from one
    step to the next exactly as its velocity says (what the separation along the step and
    the workers' ORCA assume), also where the step rounds a corner of the loop. Inactive
    slots are 0.
    """
    pick = slice(None) if env_ids is None else env_ids
    routes = (getattr(world, k)[pick] for k in ROUTE_FIELDS)
    return route_motion(*routes, time, world.config.time_step)


# -- the rules ---------------------------------------------------------------------------


def has_equipment(state) -> bool:
    """Whether ``state``'s world has equipment slots (``Q > 0``)."""
    return state.equipment_radius.shape[-1] > 0


def equipment_separation(state, robot_velocity, time_step: float):
    """``[..., Q]`` the robot's closest surface-to-surface approach to each vehicle along
    the step (:func:`~casn_marl.geometry.separation_along_step`, the workers' rule, with
    the vehicles' velocities), inf for inactive slots; negative is a collision. None in a
    world without equipment."""
    if not has_equipment(state):
        return None
    separation = separation_along_step(
        state.robot_position,
        robot_velocity,
        state.robot_radius,
        state.equipment_position,
        state.equipment_velocity,
        state.equipment_radius,
        time_step,
    )
    return namespace(separation).where(state.equipment_active, separation, float("inf"))


def equipment_penalty(state, separation, config):
    """``[..., Q]`` eq. 4's term of each vehicle: ``equipment_discomfort_factor *
    (d_min - equipment_zone) * time_step`` where the robot is inside its zone, else 0."""
    xp = namespace(separation)
    zone = config.equipment_zone
    violated = state.equipment_active & (separation < zone)
    return xp.where(
        violated, config.equipment_discomfort_factor * (separation - zone) * config.time_step, 0.0
    )


def equipment_moved(state, dt: float) -> dict:
    """The vehicles' fields of the :class:`~casn_marl.world.WorldState` after a step of
    ``dt``: moved by their velocity, the chord of the step (the world then writes their
    exact point of the loop, :func:`equipment_motion`)."""
    return {
        "equipment_position": state.equipment_position + state.equipment_velocity * dt,
        "equipment_velocity": state.equipment_velocity,
        "equipment_radius": state.equipment_radius,
        "equipment_active": state.equipment_active,
    }


def equipment_metrics(step, active, config) -> dict:
    """The step's equipment entries (:data:`EQUIPMENT_INFO_KEYS`), each ``[B]``; all False
    / 0 in a world without equipment.

    Args:
        step: the step's :class:`~casn_marl.world.rules.Transition` (its
            ``equipment_separation [B, Q]``, inf when inactive, and its outcome).
        active: ``[B, Q]`` bool.
        config: its ``equipment_zone``.

    Returns:
        ``violation_equipment`` (a vehicle closer than its zone on a step that did not end
        in success, collision or timeout, as for workers) and ``violation_separation_equipment``
        (the smallest separation to a vehicle on such a step, else 0).
    """
    timeout, collision, success = step.outcome
    separation = step.equipment_separation
    if separation is None:
        xp = namespace(step.reward)
        return {
            "violation_equipment": xp.zeros_like(collision),
            "violation_separation_equipment": xp.zeros_like(step.reward),
        }
    xp = namespace(separation)
    nearest = xp.amin_inf(xp.where(active, separation, float("inf")), 1)
    ordinary = ~(collision | success | timeout)
    violation = (nearest < config.equipment_zone) & ordinary
    return {
        "violation_equipment": violation,
        "violation_separation_equipment": xp.where(violation, nearest, 0.0),
    }


def observe_equipment(state, config, c=None, s=None) -> dict:
    """The robot's rows of the vehicles, in the column format of its worker rows
    (:func:`~casn_marl.world.rules.observe_robot`, goal frame): relative px, py, vx, vy,
    radius, distance between centres, radius sum, then (``observe_worker_type``) a zero
    type one-hot and the zone ``equipment_zone``.

    ``c, s``: ``[...]`` the cosine and sine of the goal direction, if already computed.

    Returns:
        ``equipment [..., Q, k]`` (zero rows for inactive slots) and
        ``equipment_mask [..., Q]`` bool.
    """
    xp = namespace(state.equipment_position)
    if c is None:
        to_goal = state.robot_goal - state.robot_position
        rot = xp.atan2(to_goal[..., 1], to_goal[..., 0])
        c, s = xp.cos(rot), xp.sin(rot)
    c, s = c[..., None], s[..., None]
    rel = state.equipment_position - state.robot_position[..., None, :]
    velocity = state.equipment_velocity
    rel, velocity = xp.broadcast(rel, velocity)
    radius = state.equipment_radius
    columns = [
        rel[..., 0] * c + rel[..., 1] * s,
        rel[..., 1] * c - rel[..., 0] * s,
        velocity[..., 0] * c + velocity[..., 1] * s,
        velocity[..., 1] * c - velocity[..., 0] * s,
    ]
    lead = columns[0].shape
    columns += [
        xp.expand(radius, lead),
        xp.norm(rel),
        xp.expand(radius + state.robot_radius[..., None], lead),
    ]
    if config.observe_worker_type:
        zero = xp.zeros_like(columns[0])
        columns += [zero, zero, zero, zero + config.equipment_zone]
    rows = xp.stack(columns, -1)
    mask = xp.expand(state.equipment_active, lead)
    return {
        "equipment": xp.where(mask[..., None], rows, 0.0),
        "equipment_mask": xp.copy(mask),
    }
