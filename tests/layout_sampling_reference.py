"""The layout sampler as it was first written (casn-marl before its speed-up), kept as the
reference the fast sampler is pinned to bit for bit (tests/world/test_layout_sampling_fast.py).

Every candidate of every slot is tested against every obstacle edge at once
(``[E, N, A, P, V]``), then accepted slot after slot.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import torch

from casn_marl.behaviours import SHUTTLE, STAND, WANDER, WANDER_POINTS
from casn_marl.config import CrowdConfig
from casn_marl.layout_sampling import behaviour_table, plan_width
from casn_marl.layouts import CIRCLE, Layout, LayoutTensors
from casn_marl.rng import uniform
from casn_marl.scenarios import Crowd, crowd_attributes


def clearance(t: LayoutTensors, points: torch.Tensor) -> torch.Tensor:
    """Signed distance (m) from ``points`` ``[..., 2]`` to the obstacles: the distance to
    the nearest edge, negated inside a solid polygon (``+inf`` without obstacles)."""
    if t.vertices.shape[0] == 0:
        return torch.full(points.shape[:-1], torch.inf, dtype=points.dtype, device=points.device)
    a = t.vertices.to(points.dtype)  # [P, V, 2]
    mask = t.vertex_mask
    count = mask.sum(-1, keepdim=True)  # [P, 1]
    nxt = (torch.arange(a.shape[1], device=a.device) + 1) % count  # [P, V]: ring successor
    b = torch.gather(a, 1, nxt[..., None].expand_as(a))
    x = points[..., None, None, :]  # [..., 1, 1, 2]
    d = b - a
    len_sq = (d * d).sum(-1)
    t_ = (((x - a) * d).sum(-1) / torch.where(len_sq > 0, len_sq, 1.0)).clamp(0, 1)
    dist = torch.linalg.vector_norm(x - (a + t_[..., None] * d), dim=-1)
    dist = torch.where(mask, dist, torch.inf).amin(-1)  # [..., P]
    # Even-odd crossings: inside a polygon of three or more vertices.
    px, py = points[..., None, None, 0], points[..., None, None, 1]
    ay, by = a[..., 1], b[..., 1]
    straddle = (ay > py) != (by > py)
    dy = by - ay
    x_cross = a[..., 0] + (py - ay) * d[..., 0] / torch.where(dy == 0, 1.0, dy)
    crossings = (straddle & (px < x_cross) & mask).sum(-1)
    inside = (crossings % 2 == 1) & (count[..., 0] > 2)
    return torch.where(inside, -dist, dist).amin(-1)


#: Candidates drawn per worker.
ATTEMPTS = 48
# Streams of casn_marl.rng (those of casn_marl.scenarios are 1-6).
_S_LAYOUT_WORKER, _S_LAYOUT_ROBOT = 11, 12
# The wander points' stream, and the candidates drawn per point.
_S_WANDER, _WANDER_ATTEMPTS = 21, 8
# CrowdNav's discomfort distance: the spacing between placed agents.
_SPACING = 0.2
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


def vehicle_room(points: torch.Tensor, vehicles, radius: torch.Tensor) -> torch.Tensor:
    """``[E, A]`` how far discs of ``radius [E]`` at ``points [E, A, 2]`` keep clear of the
    vehicles ``(position [E, Q, 2], radius [E, Q])`` beyond the radius sums and spacing."""
    position, v_radius = vehicles
    gap = (radius[:, None] + v_radius + _SPACING)[:, None]  # [E, 1, Q]
    return (torch.linalg.vector_norm(points[:, :, None] - position[:, None], dim=-1) - gap).amin(-1)


def sample_robot(
    t: LayoutTensors, seeds: torch.Tensor, radius: float, *, dtype=torch.float32, vehicles=None
):
    """The robot's start and goal ``[E, 2]`` in the layout's robot regions, by seed, the
    first of ``ATTEMPTS`` candidates whose disc of ``radius`` clears the obstacles (and,
    for the start, has room from the ``vehicles`` at time 0; else the obstacle-clear start
    with the most room).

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
        clear = clearance(t, pts) > radius
        if not bool(clear.any(-1).all()):
            raise ValueError(f"layout: no room for the robot's {('start', 'goal')[role]}")
        pick = clear.to(torch.int8).argmax(-1)
        if role == 0 and vehicles is not None:
            full = torch.full((pts.shape[0],), radius, dtype=pts.dtype)
            room = vehicle_room(pts, vehicles, full)
            ok = clear & (room >= 0)
            best = torch.where(clear, room, -torch.inf).argmax(-1)
            pick = torch.where(ok.any(-1), ok.to(torch.int8).argmax(-1), best)
        out.append(pts[torch.arange(pts.shape[0]), pick])
    return out[0], out[1]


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
    # Envs are independent: chunks bound the [E, N, A, P, V] obstacle tests' memory.
    edges = max(1, t.vertices.shape[0] * t.vertices.shape[1])
    chunk = max(1, _CHUNK_ELEMENTS // (max(n, 1) * ATTEMPTS * edges))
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
    type_weights = torch.where(own, t.route_weight.double(), 0.0)[worker_type]  # [E, N, Q]
    route = _pick(type_weights, u[..., 0])  # [E, N, A]
    spawn_idx, spawn_area = _route_regions(t, 2)
    goal_idx, goal_area = _route_regions(t, 3)
    k = _pick(spawn_area[route], u[..., 1:2])[..., 0]
    spawn = spawn_idx[route].gather(-1, k[..., None])[..., 0]
    k = _pick(goal_area[route], u[..., 4:5])[..., 0]
    goal_region = goal_idx[route].gather(-1, k[..., None])[..., 0]
    start = _in_region(t, spawn, u[..., 2], u[..., 3])  # [E, N, A, 2]
    goal = _in_region(t, goal_region, u[..., 5], u[..., 6])
    stays = static[..., None]
    if behaviours is not None:  # standing and wandering workers stay at their spot
        kind = behaviours[worker_type[..., None], route]  # [E, N, A]
        stays = stays | (kind == STAND) | (kind == WANDER)
    goal = torch.where(stays[..., None], start, goal)
    r = radius[..., None]
    fits = (clearance(t, start) > r) & (clearance(t, goal) > r)  # [E, N, A]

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
        # How far each candidate keeps clear of the placed agents (>= 0: by the spacing).
        room_s = torch.linalg.vector_norm(s_i[:, :, None] - ps[:, None], dim=-1) - gap
        room_g = torch.linalg.vector_norm(g_i[:, :, None] - pg[:, None], dim=-1) - gap
        room = torch.minimum(room_s.amin(-1), room_g.amin(-1))  # [E, A]
        if vehicles is not None:  # the starts keep clear of the vehicles at time 0
            room = torch.minimum(room, vehicle_room(s_i, vehicles, radius[:, i]))
        here = active[:, i]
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
        ok = clearance(t, cand) > c.radius[rows][..., None, None]  # [E, N, P, A]
        first = cand.gather(
            3, ok.to(torch.int8).argmax(-1)[..., None, None].expand(*ok.shape[:3], 1, 2)
        )
        out.append(torch.where(ok.any(-1)[..., None], first[..., 0, :], start[..., 0, :]))
    return torch.cat(out)[:e]
