"""Starts and goals inside a layout's regions, by episode seed, clear of its obstacles.

Each worker takes a route of its type (by the routes' weights; a type without routes of
its own takes any route), a start in one of the route's spawn regions and a goal in one
of its goal regions (each region by its area, the point uniform in it). ``ATTEMPTS``
candidates of every worker are drawn at once from its env's seed (:mod:`casn_marl.rng`)
and the first one that keeps its disc clear of the obstacles and, by CrowdNav's 0.2 m
spacing, of the robot and the workers placed before it wins: no rejection loop, only the
acceptance runs worker slot after worker slot (each depends on the earlier ones). Where
no candidate has that room (a crowd too dense for its regions), the one clear of the
obstacles that keeps farthest from the others is taken: never inside an obstacle. Static
workers (``static_in_activity``) stand at their start, which is also their goal.

The robot is placed the same way in the layout's robot regions (:func:`sample_robot`).

Moving equipment: a layout's vehicles stand, at time 0, where the world places them at
reset (:func:`vehicle_starts`, a pure function of the seed). The robot's start and every
worker's start keep clear of them as of the agents placed before, by the radius sum plus
the same 0.2 m spacing (not the equipment zone: the starts follow one spacing rule, and
the zone is the robot's penalty, not a placement rule); a start that no candidate can keep
clear takes the one that keeps farthest, as above. Goals are not tested against the
vehicles (they move on). A layout without equipment (``open`` among them) samples as it
did without vehicles, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import torch

from .behaviours import BEHAVIOURS, SHUTTLE, STAND, WANDER, WANDER_POINTS, behaviour_codes
from .config import CrowdConfig
from .layouts import CIRCLE, Layout, LayoutTensors, clearance
from .rng import uniform
from .scenarios import Crowd, crowd_attributes

__all__ = [
    "ATTEMPTS",
    "LayoutCrowd",
    "sample_layout_crowd",
    "sample_robot",
    "vehicle_starts",
    "clearance",
    "plan_width",
    "behaviour_table",
    "worker_plans",
]

#: Candidates drawn per worker.
ATTEMPTS = 48
# Streams of casn_marl.rng (those of casn_marl.scenarios are 1-6).
_S_LAYOUT_WORKER, _S_LAYOUT_ROBOT = 11, 12
# The wander points' stream, and the candidates drawn per point.
_S_WANDER, _WANDER_ATTEMPTS = 21, 8
# The wander candidates tested up front; the rest only where none of these fits.
_WANDER_HEAD = 2
# CrowdNav's discomfort distance: the spacing between placed agents.
_SPACING = 0.2
# Candidates tested against the obstacles up front; the rest only where none of these
# is taken (the first fitting candidate is nearly always among them).
_HEAD = 4
# The ranges of candidates tested next, in turn, for a slot none of whose tested ones is
# taken.
_TIERS = ((_HEAD, 12), (12, ATTEMPTS))
# Elements of the largest obstacle test per chunk of envs (candidates x edges).
_CHUNK_ELEMENTS = 1 << 22


class LayoutCrowd(NamedTuple):
    """A crowd placed in a layout: the :class:`~casn_marl.scenarios.Crowd` and ``route``
    ``[E, N]`` int64, the route each worker took (index into ``LayoutTensors.route_type``;
    -1 for inactive slots)."""

    crowd: Crowd
    route: torch.Tensor


def _in_region(t: LayoutTensors, region: torch.Tensor, u: torch.Tensor, v: torch.Tensor):
    """Points ``[..., 2]`` in regions ``region`` ``[...]`` (rows of ``t.regions``) from
    uniforms ``u, v`` ``[...]``: a box's ``x0 + (x1 - x0) u``, a disc's ``r sqrt(u)``."""
    kind, p0, p1, p2, p3 = t.regions.to(u.dtype)[region].unbind(-1)
    rect = torch.stack((p0 + (p2 - p0) * u, p1 + (p3 - p1) * v), -1)
    angle = v * (2 * math.pi)
    r = p2 * u.sqrt()
    disc = torch.stack((p0 + r * angle.cos(), p1 + r * angle.sin()), -1)
    return torch.where((kind == CIRCLE)[..., None], disc, rect)


def _pick(weights: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Indices drawn by inverse CDF: ``weights`` ``[..., K]`` (rows broadcast against
    ``u`` ``[..., A]``), ``u`` uniform in [0, 1)."""
    cdf = weights.double().cumsum(-1)
    cdf = cdf / cdf[..., -1:].clamp_min(1e-300)
    cdf[..., -1] = 1.0 + 1e-12
    return torch.searchsorted(cdf.contiguous(), u.double().contiguous(), right=True)


def _role_weights(t: LayoutTensors, roles: torch.Tensor) -> torch.Tensor:
    """``[..., R]`` area weights of the regions of role ``roles`` ``[...]``."""
    return torch.where(t.region_role == roles[..., None], t.region_area.double(), 0.0)


def vehicle_starts(config: CrowdConfig, seeds: torch.Tensor, dtype=torch.float32):
    """The vehicles of ``config``'s layout at time 0 of the episodes of ``seeds [E]``:
    ``(position [E, Q, 2], radius [E, Q])`` (m), each the point of its loop at its phase
    (:func:`~casn_marl.world.equipment.equipment_phase`), where the world's reset puts it;
    None for a layout without equipment (``open`` among them)."""
    if config.layout == "open":
        return None
    from .world.equipment import equipment_phase, equipment_tensors  # late: a cycle

    t = equipment_tensors(config, dtype, seeds.device)
    q = t.radius.shape[0]
    if q == 0:
        return None
    arc = equipment_phase(t, seeds)  # [E, Q] metres along each loop
    slot = torch.arange(q, device=seeds.device)
    k = ((t.leg_arc <= arc[..., None]).sum(-1) - 1).clamp_min(0)  # the leg it is on
    start, leg = t.leg_start[slot, k], t.leg[slot, k]  # [E, Q, 2]
    along = (arc - t.leg_arc[slot, k]) / torch.linalg.vector_norm(leg, dim=-1).clamp_min(1e-12)
    return start + along.clamp(0.0, 1.0)[..., None] * leg, t.radius.expand(seeds.shape[0], q)


def _vehicle_room(points: torch.Tensor, vehicles, radius: torch.Tensor) -> torch.Tensor:
    """``[E, A]`` how far discs of ``radius [E]`` at ``points [E, A, 2]`` keep clear (m)
    of the ``vehicles`` (:func:`vehicle_starts`) beyond the radius sums and the spacing."""
    position, v_radius = vehicles
    gap = (radius[:, None] + v_radius + _SPACING)[:, None]  # [E, 1, Q]
    room = torch.linalg.vector_norm(points[:, :, None] - position[:, None], dim=-1) - gap
    return room.amin(-1)


def sample_robot(
    t: LayoutTensors, seeds: torch.Tensor, radius: float, *, dtype=torch.float32, vehicles=None
):
    """The robot's start and goal ``[E, 2]`` in the layout's robot regions, by seed, the
    first of ``ATTEMPTS`` candidates whose disc of ``radius`` clears the obstacles and, for
    the start, the ``vehicles`` at time 0 (:func:`vehicle_starts`, or None: none) by the
    spacing; where no start candidate clears the vehicles, the obstacle-clear one that
    keeps farthest from them.

    Raises:
        ValueError: the layout has no robot regions, or no candidate fits.
    """
    if not bool((t.region_role == 0).any() & (t.region_role == 1).any()):
        raise ValueError("layout: has no [robot] start and goal regions")
    seeds = seeds.to(torch.int64)
    attempts = torch.arange(ATTEMPTS, device=seeds.device)
    out = []
    for role in (0, 1):
        u = uniform(
            seeds[:, None, None], _S_LAYOUT_ROBOT, role, attempts[None, :, None],
            torch.arange(3, device=seeds.device)[None, None], dtype=dtype,
        )  # fmt: skip  # [E, A, 3]
        weights = _role_weights(t, torch.tensor(role, device=seeds.device))
        region = _pick(weights.expand(*u.shape[:2], -1), u[..., :1])[..., 0]
        pts = _in_region(t, region, u[..., 1], u[..., 2])
        if role == 0 and vehicles is not None:
            out.append(_robot_start_clear_of(t, pts, radius, vehicles))
            continue
        ok = torch.zeros(pts.shape[:2], dtype=torch.bool, device=seeds.device)
        ok[:, :_HEAD] = clearance(t, pts[:, :_HEAD]) > radius
        rest = (~ok.any(-1)).nonzero()[:, 0]  # rows whose first candidates all fail
        if rest.numel():
            ok[rest, _HEAD:] = clearance(t, pts[rest, _HEAD:]) > radius
        if not bool(ok.any(-1).all()):
            raise ValueError(f"layout: no room for the robot's {('start', 'goal')[role]}")
        out.append(pts[torch.arange(pts.shape[0]), ok.to(torch.int8).argmax(-1)])
    return out[0], out[1]


def _robot_start_clear_of(t: LayoutTensors, pts: torch.Tensor, radius: float, vehicles):
    """``[E, 2]`` the robot's start among its candidates ``pts [E, A, 2]``: the first
    clear of the obstacles and with room from the ``vehicles``, else the obstacle-clear
    one with the most room (the first ``_HEAD`` tested, the rest where none of them fits)."""
    e = pts.shape[0]
    room = _vehicle_room(
        pts, vehicles, torch.full((e,), radius, dtype=pts.dtype, device=pts.device)
    )
    clear = torch.zeros(pts.shape[:2], dtype=torch.bool, device=pts.device)
    clear[:, :_HEAD] = clearance(t, pts[:, :_HEAD]) > radius
    ok = clear & (room >= 0)
    rest = (~ok.any(-1)).nonzero()[:, 0]
    if rest.numel():
        clear[rest, _HEAD:] = clearance(t, pts[rest, _HEAD:]) > radius
        ok[rest, _HEAD:] = clear[rest, _HEAD:] & (room[rest, _HEAD:] >= 0)
    if not bool(clear.any(-1).all()):
        raise ValueError("layout: no room for the robot's start")
    best = torch.where(clear, room, -torch.inf).argmax(-1)
    pick = torch.where(ok.any(-1), ok.to(torch.int8).argmax(-1), best)
    return pts[torch.arange(e, device=pts.device), pick]


def sample_layout_crowd(
    layout: Layout | LayoutTensors,
    config: CrowdConfig,
    seeds: torch.Tensor,
    n_humans: torch.Tensor | None = None,
    *,
    robot_start: torch.Tensor | None = None,
    robot_goal: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float32,
    behaviours: torch.Tensor | None = None,
    vehicles=None,
) -> LayoutCrowd:
    """Workers of ``E`` environments placed in the layout's routes (module docstring).

    Args:
        layout: a :class:`~casn_marl.layouts.Layout` or its tensors; it needs routes.
        config: counts, types, radii, speeds and ``static_in_activity``, as
            :func:`~casn_marl.scenarios.sample_crowd` reads them (not its scenario).
        seeds: ``[E]`` int64 episode seeds.
        n_humans: ``[E]`` counts, or None to draw them by seed.
        robot_start, robot_goal: ``[E, 2]`` the robot's (the config's by default), which
            the workers' starts and goals keep clear of.
        dtype: floating dtype of the result.
        behaviours: ``[3, Q]`` int64 what a worker of each type does on each route
            (:func:`behaviour_table`), or None: workers that stand or wander take their
            start as their goal (their work spot), as static ones do.
        vehicles: the layout's vehicles at time 0 (:func:`vehicle_starts`), which the
            workers' starts keep clear of, or None (none).

    Returns:
        a :class:`LayoutCrowd` with ``N = config.max_humans`` slots.

    Raises:
        ValueError: a layout without routes, or a worker none of whose ``ATTEMPTS``
            candidates clears the obstacles (the message names the slot).
    """
    t = layout.tensors(dtype=dtype, device=seeds.device) if isinstance(layout, Layout) else layout
    if t.route_type.shape[0] == 0:
        raise ValueError("layout: has no [[workers.<type>]] routes to place workers on")
    seeds = seeds.to(torch.int64)
    device, e, n = seeds.device, seeds.shape[0], config.max_humans
    if n_humans is not None:
        n_humans = torch.as_tensor(n_humans, device=device).to(torch.int64).expand(e)
    like = dict(dtype=dtype, device=device)
    if robot_start is None:
        robot_start = torch.tensor(config.robot_start, **like).expand(e, 2)
    if robot_goal is None:
        robot_goal = torch.tensor(config.robot_goal, **like).expand(e, 2)
    # Envs are independent: chunks bound the memory of the obstacle tests (the first
    # candidates of every slot [E, N, _HEAD, P, V], the rest of one slot's [E, A, P, V])
    # and of the candidates' draws [E, N, A, 7].
    edges = max(1, t.vertices.shape[0] * t.vertices.shape[1])
    n1 = max(n, 1)
    cost = max(n1 * _HEAD * edges, ATTEMPTS * edges, n1 * ATTEMPTS * 8)
    chunk = max(1, _CHUNK_ELEMENTS // cost)
    parts = [
        _sample_chunk(
            t,
            config,
            seeds[a : a + chunk],
            None if n_humans is None else n_humans[a : a + chunk],
            robot_start[a : a + chunk],
            robot_goal[a : a + chunk],
            dtype,
            behaviours,
            None if vehicles is None else tuple(v[a : a + chunk] for v in vehicles),
        )  # fmt: skip
        for a in range(0, e, chunk)
    ] or [
        _sample_chunk(
            t, config, seeds, n_humans, robot_start, robot_goal, dtype, behaviours, vehicles
        )
    ]
    crowd = Crowd(
        *(
            None
            if getattr(parts[0].crowd, f) is None
            else torch.cat([getattr(p.crowd, f) for p in parts])
            for f in Crowd.__dataclass_fields__
        )
    )
    return LayoutCrowd(crowd, torch.cat([p.route for p in parts]))


def _route_regions(t: LayoutTensors, role_of_route: int):
    """Per route, its regions of role ``role_of_route + 2 * route``: ``(index [Q, K],
    area [Q, K])``, padded with area 0."""
    q = t.route_type.shape[0]
    want = role_of_route + 2 * torch.arange(q, device=t.regions.device)
    member = t.region_role[None] == want[:, None]  # [Q, R]
    k = max(1, int(member.sum(-1).max()))
    order = torch.argsort((~member).to(torch.int8), dim=-1, stable=True)[:, :k]
    area = torch.where(member, t.region_area.double(), 0.0).gather(-1, order)
    return order, area


def _fits(t: LayoutTensors, start: torch.Tensor, goal: torch.Tensor, radius: torch.Tensor):
    """``[...]`` whether the discs of ``radius`` ``[...]`` (m) at ``start`` and ``goal``
    ``[..., 2]`` both clear the obstacles."""
    return (clearance(t, start) > radius) & (clearance(t, goal) > radius)


def _candidates(t: LayoutTensors, tables, u: torch.Tensor, worker_type, static):
    """Candidates from their uniforms ``u`` ``[..., A, 7]``: ``(route [..., A], start
    [..., A, 2], goal [..., A, 2])`` of workers of ``worker_type`` ``[...]`` (static
    ``[..., 1]``), by ``tables`` (per type its routes' weights ``[3, Q]``, the routes'
    spawn and goal regions, the behaviour table or None)."""
    type_weights, (spawn_idx, spawn_area), (goal_idx, goal_area), behaviours = tables
    route = _pick(type_weights[worker_type], u[..., 0])
    k = _pick(spawn_area[route], u[..., 1:2])[..., 0]
    spawn = spawn_idx[route].gather(-1, k[..., None])[..., 0]
    k = _pick(goal_area[route], u[..., 4:5])[..., 0]
    goal_region = goal_idx[route].gather(-1, k[..., None])[..., 0]
    start = _in_region(t, spawn, u[..., 2], u[..., 3])
    goal = _in_region(t, goal_region, u[..., 5], u[..., 6])
    stays = static
    if behaviours is not None:  # standing and wandering workers stay at their spot
        kind = behaviours[worker_type[..., None], route]
        stays = stays | (kind == STAND) | (kind == WANDER)
    return route, start, torch.where(stays[..., None], start, goal)


def _room(start, goal, placed_start, placed_goal, gap, vehicles=None, radius=None):
    """``[E, A]`` how far candidates ``start, goal`` ``[E, A, 2]`` keep clear (m) of the
    placed agents ``placed_*`` ``[E, P, 2]`` beyond the ``gap`` ``[E, 1, P]`` (their radius
    sums and the spacing): the nearer of start and goal; and the start of the
    ``vehicles`` (:func:`vehicle_starts`) for discs of ``radius [E]``, where given."""
    room_s = torch.linalg.vector_norm(start[:, :, None] - placed_start[:, None], dim=-1) - gap
    room_g = torch.linalg.vector_norm(goal[:, :, None] - placed_goal[:, None], dim=-1) - gap
    room = torch.minimum(room_s.amin(-1), room_g.amin(-1))
    if vehicles is None:
        return room
    return torch.minimum(room, _vehicle_room(start, vehicles, radius))


def _sample_chunk(
    t, config, seeds, n_humans, robot_start, robot_goal, dtype, behaviours=None, vehicles=None
) -> LayoutCrowd:
    """:func:`sample_layout_crowd` for one chunk of envs."""
    device, e, n = seeds.device, seeds.shape[0], config.max_humans
    active, worker_type, static, v_pref, radius, _ = crowd_attributes(
        config, seeds, n_humans, dtype
    )
    like = dict(dtype=dtype, device=device)
    # Candidates of every slot and attempt: route, spawn region and point, goal region
    # and point (7 uniforms each, a pure function of seed, slot, attempt and component).
    slots = torch.arange(n, device=device)
    u = uniform(
        seeds[:, None, None, None], _S_LAYOUT_WORKER, slots[None, :, None, None],
        torch.arange(ATTEMPTS, device=device)[None, None, :, None],
        torch.arange(7, device=device)[None, None, None], dtype=dtype,
    )  # fmt: skip  # [E, N, A, 7]
    own = t.route_type[None] == torch.arange(3, device=device)[:, None]  # [3, Q]
    own = own | ~own.any(-1, keepdim=True)  # a type without routes takes any route
    tables = (torch.where(own, t.route_weight.double(), 0.0), _route_regions(t, 2),
              _route_regions(t, 3), behaviours)  # fmt: skip
    # Each candidate is made, and tested against the obstacles, lazily: the first _HEAD
    # of every slot now, the rest only where the slot's pick needs them.
    route = torch.zeros(u.shape[:-1], dtype=torch.long, device=device)  # [E, N, A]
    start = torch.zeros((*u.shape[:-1], 2), **like)  # [E, N, A, 2]
    goal = torch.zeros_like(start)
    fits = torch.zeros(u.shape[:-1], dtype=torch.bool, device=device)  # [E, N, A]
    route[..., :_HEAD], start[..., :_HEAD, :], goal[..., :_HEAD, :] = _candidates(
        t, tables, u[..., :_HEAD, :], worker_type, static[..., None]
    )
    fits[..., :_HEAD] = _fits(t, start[..., :_HEAD, :], goal[..., :_HEAD, :], radius[..., None])

    # Accept slot after slot: clear of the robot and of the workers placed before.
    placed_s = [robot_start]
    placed_g = [robot_goal]
    placed_r = [torch.full((e,), config.robot_radius, **like)]
    rows = torch.arange(e, device=device)
    pos = torch.zeros((e, n, 2), **like)
    goals = torch.zeros((e, n, 2), **like)
    taken = torch.full((e, n), -1, dtype=torch.long, device=device)
    for i in range(n):
        s_i, g_i = start[:, i], goal[:, i]  # [E, A, 2]
        ps, pg, pr = torch.stack(placed_s, 1), torch.stack(placed_g, 1), torch.stack(placed_r, 1)
        gap = (radius[:, i, None] + pr + _SPACING)[:, None]  # [E, 1, P]
        # How far each candidate keeps clear of the placed agents (>= 0: by the spacing),
        # like its fit only for the candidates tested (-inf for the others).
        room = torch.full(fits.shape[::2], -torch.inf, **like)  # [E, A]
        room[:, :_HEAD] = _room(s_i[:, :_HEAD], g_i[:, :_HEAD], ps, pg, gap, vehicles, radius[:, i])
        here = active[:, i]
        # The pick is among the candidates tested so far where one of them fits and has
        # room; elsewhere the next ones are tested, in the end all of them.
        for lo, hi in _TIERS:
            chosen = fits[:, i, :lo] & (room[:, :lo] >= 0)
            rest = (here & ~chosen.any(-1)).nonzero()[:, 0]
            if rest.numel():
                route[rest, i, lo:hi], s_i[rest, lo:hi], g_i[rest, lo:hi] = _candidates(
                    t, tables, u[rest, i, lo:hi], worker_type[rest, i], static[rest, i, None]
                )
                s_r, g_r = s_i[rest, lo:hi], g_i[rest, lo:hi]
                fits[rest, i, lo:hi] = _fits(t, s_r, g_r, radius[rest, i, None])
                near = None if vehicles is None else tuple(v[rest] for v in vehicles)
                room[rest, lo:hi] = _room(
                    s_r, g_r, ps[rest], pg[rest], gap[rest], near, radius[rest, i]
                )
        if bool((here & ~fits[:, i].any(-1)).any()):
            raise ValueError(
                f"layout: none of {ATTEMPTS} candidates of worker {i} clears the "
                "obstacles; its route's regions are (nearly) all inside them"
            )
        # The first candidate with room; where none has, the one with the most.
        ok = fits[:, i] & (room >= 0)
        best = torch.where(fits[:, i], room, -torch.inf).argmax(-1)
        pick = torch.where(ok.any(-1), ok.to(torch.int8).argmax(-1), best)
        pos[:, i] = torch.where(here[:, None], s_i[rows, pick], 0.0)
        goals[:, i] = torch.where(here[:, None], g_i[rows, pick], 0.0)
        taken[:, i] = torch.where(here, route[:, i][rows, pick], -1)
        placed_s.append(pos[:, i])
        placed_g.append(goals[:, i])
        # Inactive slots are placed nowhere: a negative radius keeps them out of the way.
        placed_r.append(torch.where(here, radius[:, i], -1e6))
    crowd = Crowd(pos, goals, radius, v_pref, worker_type, static, active)
    return LayoutCrowd(crowd, taken)


# --------------------------------------------------------------------------------------
# what the workers do there (casn_marl.behaviours)
# --------------------------------------------------------------------------------------


def plan_width(layout: Layout) -> int:
    """W, the longest plan a worker of ``layout`` can take: a shuttle over the most
    waypoints of a route (there and back, ``2 k + 2``), or a wander (0 without routes)."""
    routes = [r for rs in layout.routes.values() for r in rs]
    if not routes:
        return 0
    k = max(len(r.waypoints) for r in routes)
    return max(2 * k + 2, WANDER_POINTS + 1)


def behaviour_table(layout: Layout, config: CrowdConfig, device=None) -> torch.Tensor:
    """``[3, Q]`` int64: the behaviour code (:data:`~casn_marl.behaviours.BEHAVIOURS`) of a
    worker of each type on each route of ``layout``: ``config.worker_behaviour``'s for
    its type, else the route's ``behaviour``, else the type's default."""
    routes = [r for rs in layout.routes.values() for r in rs]
    own = [-1 if r.behaviour is None else BEHAVIOURS.index(r.behaviour) for r in routes]
    override, default = behaviour_codes(config.worker_behaviour)
    table = [
        [o if o >= 0 else (r if r >= 0 else d) for r in own]
        for o, d in zip(override, default, strict=True)
    ]
    return torch.tensor(table, dtype=torch.int64, device=device).reshape(3, len(routes))


def worker_plans(layout: Layout, config: CrowdConfig, seeds, placed: LayoutCrowd) -> Crowd:
    """The crowd of ``placed`` with each worker's behaviour (:mod:`casn_marl.behaviours`)
    made into a plan, a pure function of the seeds ``[E]`` and the config.

    Per worker: ``cross`` takes its route's waypoints then its goal (no plan without
    waypoints: the crowd of today); ``shuttle`` the waypoints, the goal, the waypoints
    back and its start, looped; ``wander`` :data:`~casn_marl.behaviours.WANDER_POINTS`
    points within its route's ``wander_radius`` of its start (each clear of the obstacles
    by its radius, else the start itself) then the start, looped, at most at
    ``wander_speed``; ``stand`` (and every static worker) stands at its start.

    Returns:
        the :class:`~casn_marl.scenarios.Crowd` with ``goal`` its plan's first point,
        ``static`` set for standing workers, and ``waypoints [E, N, W, 2]``
        (:func:`plan_width`), ``waypoint_count [E, N]`` and ``waypoint_loop [E, N]``.
    """
    c, route = placed.crowd, placed.route
    dtype, device = c.position.dtype, c.position.device
    t = layout.cached_tensors(dtype, device)
    routes = [r for rs in layout.routes.values() for r in rs]  # LayoutTensors' route order
    q = route.clamp_min(0)  # [E, N]
    per_route = lambda xs, **kw: torch.tensor(xs, device=device, **kw)[q]
    kind = behaviour_table(layout, config, device)[c.worker_type, q]
    kind = torch.where(c.active & ~c.static, kind, STAND)  # [E, N]

    # Every point a plan may take: the route's waypoints (K), the goal, the start, and
    # the wander points; each plan is a row of indices into them.
    k_max = t.waypoints.shape[1]
    k = t.waypoint_count[q][..., None]  # [E, N, 1]
    if bool((kind == WANDER).any()):
        reach = per_route([r.wander_radius for r in routes], dtype=dtype)
        wander = _wander_points(t, seeds, c, reach)
    else:  # nobody wanders: no candidates to test against the obstacles
        wander = c.position[:, :, None].expand(-1, -1, WANDER_POINTS, -1)
    points = torch.cat([t.waypoints[q], c.goal[:, :, None], c.position[:, :, None], wander], 2)
    goal_at, start_at = k_max, k_max + 1
    j = torch.arange(plan_width(layout), device=device)  # [W]
    there = torch.where(j < k, j, goal_at)
    back = torch.where(j <= 2 * k, 2 * k - j, start_at)
    shuttle = torch.where(j <= k, there, back)
    roam = torch.where(j < WANDER_POINTS, start_at + 1 + j, start_at)
    index = torch.where((kind == SHUTTLE)[..., None], shuttle, there)
    index = torch.where((kind == WANDER)[..., None], roam, index)
    waypoints = points.gather(2, index[..., None].expand(*index.shape, 2))
    count = torch.where(k[..., 0] > 0, k[..., 0] + 1, 0)  # cross
    count = torch.where(kind == SHUTTLE, 2 * k[..., 0] + 2, count)
    count = torch.where(kind == WANDER, WANDER_POINTS + 1, count)
    count = torch.where(kind == STAND, 0, count)
    loop = ((kind == SHUTTLE) | (kind == WANDER)) & (count > 0)

    stand = (kind == STAND) & c.active
    goal = torch.where((count > 0)[..., None], waypoints[:, :, 0], c.goal)
    goal = torch.where(stand[..., None], c.position, goal)
    slow = torch.minimum(c.v_pref, per_route([r.wander_speed for r in routes], dtype=dtype))
    return replace(
        c, goal=goal, static=c.static | stand,
        v_pref=torch.where(kind == WANDER, slow, c.v_pref),
        waypoints=waypoints, waypoint_count=count, waypoint_loop=loop,
    )  # fmt: skip


def _wander_points(t: LayoutTensors, seeds, c: Crowd, reach: torch.Tensor) -> torch.Tensor:
    """``[E, N, P, 2]`` wander points within ``reach`` ``[E, N]`` (m) of each worker's
    start, uniform in the disc: the first of ``_WANDER_ATTEMPTS`` candidates whose disc
    clears the obstacles, else the start."""
    e, n = c.active.shape
    device = seeds.device
    edges = max(1, t.vertices.shape[0] * t.vertices.shape[1])
    chunk = max(1, _CHUNK_ELEMENTS // (max(n, 1) * WANDER_POINTS * _WANDER_ATTEMPTS * edges))
    out = []
    for a in range(0, max(e, 1), chunk):
        rows = slice(a, a + chunk)
        u = uniform(
            seeds[rows].to(torch.int64)[:, None, None, None, None], _S_WANDER,
            torch.arange(n, device=device)[None, :, None, None, None],
            torch.arange(WANDER_POINTS, device=device)[None, None, :, None, None],
            torch.arange(_WANDER_ATTEMPTS, device=device)[None, None, None, :, None],
            torch.arange(2, device=device), dtype=c.position.dtype,
        )  # fmt: skip  # [E, N, P, A, 2]
        r = reach[rows][..., None, None] * u[..., 0].sqrt()
        angle = u[..., 1] * (2 * math.pi)
        start = c.position[rows][:, :, None, None]
        cand = start + torch.stack((r * angle.cos(), r * angle.sin()), -1)
        # [E, N, P, A], tested lazily (_WANDER_HEAD).
        radius = c.radius[rows][..., None, None]
        ok = torch.zeros(cand.shape[:-1], dtype=torch.bool, device=device)
        ok[..., :_WANDER_HEAD] = clearance(t, cand[..., :_WANDER_HEAD, :]) > radius
        rest = (~ok.any(-1)).nonzero(as_tuple=True)
        if rest[0].numel():
            ok[(*rest, slice(_WANDER_HEAD, None))] = (
                clearance(t, cand[rest][:, _WANDER_HEAD:]) > c.radius[rows][rest[:2]][:, None]
            )
        first = cand.gather(
            3, ok.to(torch.int8).argmax(-1)[..., None, None].expand(*ok.shape[:3], 1, 2)
        )
        out.append(torch.where(ok.any(-1)[..., None], first[..., 0, :], start[..., 0, :]))
    return torch.cat(out)[:e]
