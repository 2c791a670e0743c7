"""Site layouts as data: obstacles, spawn and goal regions, waypoints, read from TOML.

The shipped layouts are ``casn_marl/data/layouts/*.toml``, linked from the repository's
``layouts/``; :func:`load_layout` takes a shipped name (``"corridor"``) or a path. Units
are metres, in the world's frame (the open world's robot goes from ``(0, -4)`` to
``(0, 4)``):

```toml
name = "corridor"                 # optional, default: the file's stem
description = "..."               # optional
bounds = [-5.0, -6.0, 5.0, 6.0]   # optional x0, y0, x1, y1: the site's extent

[[obstacle]]                      # a solid polygon, counter-clockwise (agents stay
kind = "wall"                     # outside); two vertices: a thin wall seen from both
vertices = [[-1.55, -5.0], [-1.25, -5.0], [-1.25, 5.0], [-1.55, 5.0]]   # sides
                                  # kind: wall, column, stack, work_face or block

[robot]                           # where the robot starts and where it goes
start = { rect = [-0.3, -4.3, 0.3, -3.7] }     # a region: rect = [x0, y0, x1, y1]
goal = { circle = [0.0, 4.0, 0.3] }            # or circle = [cx, cy, r], or a list

[[workers.normal]]                # routes of a worker type (normal, load_carrying,
spawn = { rect = [-1.0, -4.8, 1.0, -3.0] }     # in_activity): where it starts, where
goal = { rect = [-1.0, 3.0, 1.0, 4.8] }        # it goes, optional waypoints on the way,
waypoints = [[0.0, 0.0]]                       # optional weight (default 1)
weight = 1.0
behaviour = "cross"               # optional: cross, shuttle, stand or wander (default
                                  # by type: casn_marl.behaviours.DEFAULT_BEHAVIOURS)

[[workers.in_activity]]           # work spots stand for spawn and goal: discs of 0.2 m
work_spots = [[3.5, -2.0], [3.5, 2.0]]         # around each spot
behaviour = "wander"              # wander_radius = 0.5 (m), wander_speed = 0.3 (m/s)
```

A layout without obstacles, robot or workers (``open``) leaves the placement to the
config's scenario: the open world of today, bit for bit. A layout with obstacles must
let a 0.3 m disc get from each start region to its goal region (and its waypoints)
inside its bounds: a flood fill on a 0.1 m grid checks it. Every error names the file and
the field (``corridor.toml: obstacle[1].vertices: ...``). The tensors a batched world
reads come from :meth:`Layout.tensors`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from os import PathLike
from pathlib import Path
from typing import Any, NamedTuple

import torch

from .behaviours import ROUTE_BEHAVIOUR_KEYS, WORK_SPOT_RADIUS, parse_route_behaviour
from .orca_obstacles import ObstacleSet, build_obstacles
from .shipped import DATA_DIR, shipped_file
from .worker_types import WorkerType

__all__ = [
    "OBSTACLE_KINDS",
    "Region",
    "Route",
    "Layout",
    "LayoutTensors",
    "available_layouts",
    "clearance",
    "load_layout",
    "layout_from_dict",
]

LAYOUT_DIR = DATA_DIR / "layouts"

#: What an obstacle may be (for drawing and the docs; ORCA treats them alike).
OBSTACLE_KINDS = ("wall", "column", "stack", "work_face", "block")
#: Worker type names, in :class:`~casn_marl.worker_types.WorkerType` order.
WORKER_TYPE_NAMES = tuple(t.name.lower() for t in WorkerType)

_TOP_KEYS = ("name", "description", "bounds", "obstacle", "robot", "workers")
_OBSTACLE_KEYS = ("kind", "vertices", "name")
_ROBOT_KEYS = ("start", "goal")
_ROUTE_KEYS = ("spawn", "goal", "waypoints", "weight", *ROUTE_BEHAVIOUR_KEYS)
_SHAPES = {"rect": 4, "circle": 3}
# Region kinds in the region table of LayoutTensors.
RECT, CIRCLE = 0, 1
# Points per side of the grid that checks a region is not all inside obstacles.
_PROBE = 24
#: The path check's grid step (m) and the disc (m) that must get through.
PATH_RESOLUTION = 0.1
PATH_RADIUS = 0.3


@dataclass(frozen=True)
class Region:
    """An axis-aligned box (``kind == "rect"``, ``params = (x0, y0, x1, y1)``) or a disc
    (``"circle"``, ``params = (cx, cy, r)``), in metres."""

    kind: str
    params: tuple[float, ...]

    @property
    def area(self) -> float:
        if self.kind == "rect":
            x0, y0, x1, y1 = self.params
            return (x1 - x0) * (y1 - y0)
        return math.pi * self.params[2] ** 2

    def probe(self) -> torch.Tensor:
        """``[P, 2]`` float64 points spread over the region (a grid, clipped to a disc)."""
        u = (torch.arange(_PROBE, dtype=torch.float64) + 0.5) / _PROBE
        gx, gy = torch.meshgrid(u, u, indexing="ij")
        if self.kind == "rect":
            x0, y0, x1, y1 = self.params
            return torch.stack((x0 + (x1 - x0) * gx, y0 + (y1 - y0) * gy), -1).reshape(-1, 2)
        cx, cy, r = self.params
        pts = torch.stack((2 * gx - 1, 2 * gy - 1), -1).reshape(-1, 2)
        pts = pts[(pts * pts).sum(-1) <= 1.0]
        return torch.tensor([cx, cy], dtype=torch.float64) + r * pts


@dataclass(frozen=True)
class Route:
    """Where a worker of a type starts (one of ``spawn``, weighted by area), where it goes
    and the waypoints it passes in order; routes of a type are drawn by ``weight``."""

    spawn: tuple[Region, ...]
    goal: tuple[Region, ...]
    waypoints: tuple[tuple[float, float], ...] = ()
    weight: float = 1.0
    # What its workers do (casn_marl.behaviours): None takes the type's default.
    behaviour: str | None = None
    work_spots: tuple[tuple[float, float], ...] = ()
    wander_radius: float = 0.5
    wander_speed: float = 0.3


@dataclass(frozen=True)
class Layout:
    """A parsed, validated layout (see the module docstring for the fields)."""

    name: str
    description: str = ""
    source: str = "<layout>"
    bounds: tuple[float, float, float, float] | None = None
    polygons: tuple[tuple[tuple[float, float], ...], ...] = ()
    kinds: tuple[str, ...] = ()
    robot_start: tuple[Region, ...] = ()
    robot_goal: tuple[Region, ...] = ()
    routes: dict[str, tuple[Route, ...]] = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def is_open(self) -> bool:
        """No obstacles and no regions: the config's scenario places everyone."""
        return not self.polygons and not self.robot_start and not self.routes

    def obstacles(self, dtype=torch.float32, device=None) -> ObstacleSet | None:
        """The polygons processed as RVO2 does, batch 1 (None without obstacles)."""
        if not self.polygons:
            return None
        return build_obstacles([self.polygons], dtype=dtype, device=device, name=self.source)

    def tensors(self, dtype=torch.float32, device=None) -> LayoutTensors:
        """The layout as padded tensors (see :class:`LayoutTensors`)."""
        return _tensors(self, dtype, device)

    def cached_tensors(self, dtype=torch.float32, device=None) -> LayoutTensors:
        """:meth:`tensors`, built once per dtype and device (do not modify them)."""
        key = (dtype, str(device))
        if key not in self._cache:
            self._cache[key] = self.tensors(dtype, device)
        return self._cache[key]


class LayoutTensors(NamedTuple):
    """A layout as tensors, for batched sampling and drawing.

    Attributes:
        obstacles: the processed :class:`~casn_marl.orca_obstacles.ObstacleSet`, batch 1,
            or None without obstacles.
        vertices: ``[P, V, 2]`` the polygons as given, padded; ``vertex_mask`` ``[P, V]``.
        kind: ``[P]`` int64 index into :data:`OBSTACLE_KINDS`.
        regions: ``[R, 5]`` region kind (``RECT`` 0 or ``CIRCLE`` 1) then its parameters
            (a circle's fourth is 0).
        region_area: ``[R]`` m².
        region_role: ``[R]`` int64: 0 a robot start, 1 a robot goal, ``2 + 2 * r`` a
            spawn and ``3 + 2 * r`` a goal of route ``r`` (``route_type``).
        route_type: ``[Q]`` int64 worker type of each route; ``route_weight`` ``[Q]``.
        waypoints: ``[Q, W, 2]`` each route's waypoints, padded; ``waypoint_count`` ``[Q]``.
    """

    obstacles: ObstacleSet | None
    vertices: torch.Tensor
    vertex_mask: torch.Tensor
    kind: torch.Tensor
    regions: torch.Tensor
    region_area: torch.Tensor
    region_role: torch.Tensor
    route_type: torch.Tensor
    route_weight: torch.Tensor
    waypoints: torch.Tensor
    waypoint_count: torch.Tensor


# --------------------------------------------------------------------------------------
# finding and reading
# --------------------------------------------------------------------------------------


def available_layouts() -> list[str]:
    """The shipped layouts' names."""
    return sorted(p.stem for p in LAYOUT_DIR.glob("*.toml"))


def load_layout(spec: str | PathLike | Layout) -> Layout:
    """A layout by shipped name (``"site"``), by path (``"my_site.toml"``,
    ``"layouts/room.toml"`` from any directory), or a :class:`Layout` as is.

    Raises:
        ValueError: an unknown name or missing file (the message lists the shipped
            names), invalid TOML, or an invalid field (naming the file and the field).
    """
    if isinstance(spec, Layout):
        return spec
    if not isinstance(spec, str | PathLike):
        raise ValueError(f"layout: expected a name or a path, got {spec!r}")
    text = str(spec)
    if text in available_layouts():
        path = LAYOUT_DIR / f"{text}.toml"
    else:
        path = shipped_file(spec)
        if not path.is_file():
            raise ValueError(
                f"layout: {text!r} is neither a shipped layout {available_layouts()} nor a file"
            )
    return _load(str(path), path.stat().st_mtime_ns)


@lru_cache(maxsize=64)
def _load(path: str, mtime_ns: int) -> Layout:
    """A file's layout, read once per modification (configs name layouts often)."""
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: invalid TOML: {exc}") from exc
    return layout_from_dict(data, source=path)


# --------------------------------------------------------------------------------------
# validation (each error: "<file>: <field>: ...")
# --------------------------------------------------------------------------------------


class _Fields:
    """Error wording for one file."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, name: str, message: str):
        raise ValueError(f"{self.source}: {name}: {message}")

    def keys(self, table, allowed, name: str) -> Mapping:
        if not isinstance(table, Mapping):
            self.fail(name, f"expected a table, got {table!r}")
        unknown = sorted(set(table) - set(allowed))
        if unknown:
            where = f"{name}.{unknown[0]}" if name else unknown[0]
            self.fail(where, f"unknown key; expected one of {list(allowed)}")
        return table

    def number(self, value, name: str) -> float:
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            self.fail(name, f"expected a finite number, got {value!r}")
        return float(value)

    def point(self, value, name: str) -> tuple[float, float]:
        if not isinstance(value, list) or len(value) != 2:
            self.fail(name, f"expected [x, y], got {value!r}")
        return self.number(value[0], name), self.number(value[1], name)

    def string(self, value, name: str) -> str:
        if not isinstance(value, str):
            self.fail(name, f"expected a string, got {value!r}")
        return value

    def region(self, value, name: str) -> Region:
        if not isinstance(value, Mapping) or len(value) != 1 or next(iter(value)) not in _SHAPES:
            self.fail(
                name,
                f"expected {{ rect = [x0, y0, x1, y1] }} or {{ circle = [cx, cy, r] }}, got {value!r}",
            )
        kind, raw = next(iter(value.items()))
        where = f"{name}.{kind}"
        if not isinstance(raw, list) or len(raw) != _SHAPES[kind]:
            self.fail(where, f"expected {_SHAPES[kind]} numbers, got {raw!r}")
        params = tuple(self.number(v, where) for v in raw)
        if kind == "rect" and not (params[0] < params[2] and params[1] < params[3]):
            self.fail(where, f"expected x0 < x1 and y0 < y1, got {list(params)}")
        if kind == "circle" and not params[2] > 0:
            self.fail(where, f"expected a radius > 0, got {params[2]}")
        return Region(kind, params)

    def regions(self, value, name: str) -> tuple[Region, ...]:
        if isinstance(value, list):
            if not value:
                self.fail(name, "expected at least one region")
            return tuple(self.region(v, f"{name}[{i}]") for i, v in enumerate(value))
        return (self.region(value, name),)


def _polygon(f: _Fields, raw, name: str) -> tuple[tuple[float, float], ...]:
    where = f"{name}.vertices"
    if not isinstance(raw, list) or len(raw) < 2:
        f.fail(where, f"expected a list of at least 2 [x, y] vertices, got {raw!r}")
    pts = tuple(f.point(v, f"{where}[{i}]") for i, v in enumerate(raw))
    n = len(pts)
    for i in range(n):
        if pts[i] == pts[(i + 1) % n]:
            f.fail(where, f"vertices {i} and {(i + 1) % n} coincide")
    if n > 2:
        area2 = sum(
            pts[i][0] * pts[(i + 1) % n][1] - pts[(i + 1) % n][0] * pts[i][1] for i in range(n)
        )
        if area2 <= 0:
            f.fail(where, f"expected counter-clockwise vertices (signed area {area2 / 2:g} m²)")
        for i in range(n):  # a simple polygon: no two non-adjacent edges meet
            for j in range(i + 2, n):
                if (j + 1) % n == i:
                    continue
                if _segments_meet(pts[i], pts[(i + 1) % n], pts[j], pts[(j + 1) % n]):
                    f.fail(where, f"edges {i} and {j} cross (a polygon must be simple)")
    return pts


def _segments_meet(a, b, c, d) -> bool:
    def orient(p, q, r):
        v = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
        return (v > 0) - (v < 0)

    def on(p, q, r):  # r on segment pq, given collinear
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(
            p[1], q[1]
        )

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if o1 != o2 and o3 != o4:
        return True
    return (
        (o1 == 0 and on(a, b, c))
        or (o2 == 0 and on(a, b, d))
        or (o3 == 0 and on(c, d, a))
        or (o4 == 0 and on(c, d, b))
    )


def inside_obstacles(polygons, points: torch.Tensor) -> torch.Tensor:
    """``[P]`` bool: ``points`` ``[P, 2]`` lie inside (or on) a solid polygon.

    Even-odd crossings per polygon of three or more vertices; a point on an edge counts
    as inside. Two-vertex walls have no inside.
    """
    pts = points.double()
    out = torch.zeros(pts.shape[0], dtype=torch.bool)
    for poly in polygons:
        if len(poly) < 3:
            continue
        a = torch.tensor(poly, dtype=torch.float64)
        b = a.roll(-1, 0)
        x, y = pts[:, None, 0], pts[:, None, 1]
        dy = b[:, 1] - a[:, 1]
        straddle = (a[:, 1] > y) != (b[:, 1] > y)
        x_cross = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / torch.where(dy == 0, 1.0, dy)
        inside = ((straddle & (x < x_cross)).sum(-1) % 2) == 1
        d = b - a
        t = (((pts[:, None] - a) * d).sum(-1) / (d * d).sum(-1)).clamp(0, 1)
        on_edge = ((pts[:, None] - (a + t[..., None] * d)).norm(dim=-1) < 1e-9).any(-1)
        out |= inside | on_edge
    return out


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


def _free(f: _Fields, polygons, regions, name: str) -> None:
    for i, r in enumerate(regions):
        if bool(inside_obstacles(polygons, r.probe()).all()):
            where = name if len(regions) == 1 else f"{name}[{i}]"
            f.fail(where, "the region lies inside obstacles")


def layout_from_dict(data: Mapping[str, Any], source: str = "<layout>") -> Layout:
    """Validate the parsed TOML of a layout (see the module docstring).

    Raises:
        ValueError: naming ``source`` and the field: an unknown key, a bad number or
            region, a polygon that is not simple or counter-clockwise, a region wholly
            inside obstacles, a waypoint inside one, a robot without start or goal, or a
            start with no way to its goal (``robot``, ``workers.<type>[i]``).
    """
    f = _Fields(source)
    f.keys(data, _TOP_KEYS, "")
    name = f.string(data.get("name", Path(source).stem), "name")
    description = f.string(data.get("description", ""), "description")
    bounds = None
    if "bounds" in data:
        raw = data["bounds"]
        if not isinstance(raw, list) or len(raw) != 4:
            f.fail("bounds", f"expected [x0, y0, x1, y1], got {raw!r}")
        bounds = tuple(f.number(v, "bounds") for v in raw)
        if not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
            f.fail("bounds", f"expected x0 < x1 and y0 < y1, got {list(bounds)}")

    raw_obst = data.get("obstacle", [])
    if not isinstance(raw_obst, list):
        f.fail("obstacle", "expected [[obstacle]] tables")
    polygons, kinds = [], []
    for i, o in enumerate(raw_obst):
        where = f"obstacle[{i}]"
        f.keys(o, _OBSTACLE_KEYS, where)
        if "vertices" not in o:
            f.fail(f"{where}.vertices", "missing")
        kind = f.string(o.get("kind", "block"), f"{where}.kind")
        if kind not in OBSTACLE_KINDS:
            f.fail(f"{where}.kind", f"unknown {kind!r}; choose one of {list(OBSTACLE_KINDS)}")
        if "name" in o:
            f.string(o["name"], f"{where}.name")
        polygons.append(_polygon(f, o["vertices"], where))
        kinds.append(kind)

    robot_start = robot_goal = ()
    if "robot" in data:
        robot = f.keys(data["robot"], _ROBOT_KEYS, "robot")
        for key in _ROBOT_KEYS:
            if key not in robot:
                f.fail(f"robot.{key}", "missing")
        robot_start = f.regions(robot["start"], "robot.start")
        robot_goal = f.regions(robot["goal"], "robot.goal")
        _free(f, polygons, robot_start, "robot.start")
        _free(f, polygons, robot_goal, "robot.goal")

    routes: dict[str, tuple[Route, ...]] = {}
    workers = f.keys(data.get("workers", {}), WORKER_TYPE_NAMES, "workers")
    for type_name, raw in workers.items():
        if isinstance(raw, Mapping):
            raw = [raw]
        if not isinstance(raw, list) or not raw:
            f.fail(f"workers.{type_name}", "expected [[workers.<type>]] routes")
        routes[type_name] = tuple(
            _route(f, polygons, r, f"workers.{type_name}[{i}]") for i, r in enumerate(raw)
        )
    layout = Layout(
        name=name, description=description, source=source, bounds=bounds,
        polygons=tuple(polygons), kinds=tuple(kinds), robot_start=robot_start,
        robot_goal=robot_goal, routes=routes,
    )  # fmt: skip
    _check_paths(f, layout)
    return layout


def _cells(layout: Layout):
    """The path check's grid: cell centres ``[H, W, 2]`` (float64) over the bounds, or
    over everything the layout names with a 1 m margin."""
    if layout.bounds is not None:
        x0, y0, x1, y1 = layout.bounds
    else:
        pts = [p for poly in layout.polygons for p in poly]
        regions = [*layout.robot_start, *layout.robot_goal]
        regions += [g for rs in layout.routes.values() for r in rs for g in (*r.spawn, *r.goal)]
        for r in regions:
            pr = r.probe()
            pts += [tuple(pr.amin(0).tolist()), tuple(pr.amax(0).tolist())]
        x0, y0 = (min(p[k] for p in pts) - 1.0 for k in (0, 1))
        x1, y1 = (max(p[k] for p in pts) + 1.0 for k in (0, 1))
    xs = torch.arange(x0 + PATH_RESOLUTION / 2, x1, PATH_RESOLUTION, dtype=torch.float64)
    ys = torch.arange(y0 + PATH_RESOLUTION / 2, y1, PATH_RESOLUTION, dtype=torch.float64)
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    return torch.stack((gx, gy), -1)


def _in_any(regions, cells: torch.Tensor) -> torch.Tensor:
    """``[H, W]`` bool: cell centres inside one of ``regions``."""
    out = torch.zeros(cells.shape[:-1], dtype=torch.bool)
    x, y = cells.unbind(-1)
    for r in regions:
        if r.kind == "rect":
            a, b, c, d = r.params
            out |= (x >= a) & (x <= c) & (y >= b) & (y <= d)
        else:
            cx, cy, rad = r.params
            out |= (x - cx) ** 2 + (y - cy) ** 2 <= rad * rad
    return out


def _check_paths(f: _Fields, layout: Layout) -> None:
    """Every route, and the robot, can get from its start to its goal (by its waypoints)
    as a disc of ``PATH_RADIUS``: a flood fill over a ``PATH_RESOLUTION`` grid."""
    if not layout.polygons:
        return
    cells = _cells(layout)
    free = clearance(layout.tensors(torch.float64), cells) > PATH_RADIUS
    trips = []
    if layout.robot_start:
        trips.append(("robot", layout.robot_start, layout.robot_goal, ()))
    for type_name, routes in layout.routes.items():
        for i, r in enumerate(routes):
            trips.append((f"workers.{type_name}[{i}]", r.spawn, r.goal, r.waypoints))
    for name, starts, goals, waypoints in trips:
        reach = _in_any(starts, cells) & free
        while True:  # grow through free cells to a fixed point
            grown = torch.nn.functional.max_pool2d(reach[None, None].double(), 3, 1, 1)
            grown = (grown[0, 0] > 0) & free
            if torch.equal(grown, reach):
                break
            reach = grown
        if not bool((reach & _in_any(goals, cells)).any()):
            f.fail(name, f"no path from its start to its goal for a {PATH_RADIUS} m disc")
        for k, (x, y) in enumerate(waypoints):
            near = (cells[..., 0] - x) ** 2 + (cells[..., 1] - y) ** 2 <= PATH_RESOLUTION**2
            if not bool((reach & near).any()):
                f.fail(f"{name}.waypoints[{k}]", f"{[x, y]} cannot be reached from its start")


def _route(f: _Fields, polygons, raw, where: str) -> Route:
    f.keys(raw, _ROUTE_KEYS, where)
    behaviour = parse_route_behaviour(f, raw, where)
    # Work spots, where given, are the spawn and goal regions (small discs).
    spots = tuple(Region("circle", (x, y, WORK_SPOT_RADIUS)) for x, y in behaviour["work_spots"])
    for key in ("spawn", "goal"):
        if key not in raw and not spots:
            f.fail(f"{where}.{key}", "missing (give it, or work_spots)")
    spawn = f.regions(raw["spawn"], f"{where}.spawn") if "spawn" in raw else spots
    goal = f.regions(raw["goal"], f"{where}.goal") if "goal" in raw else spots
    if spots:
        bad = inside_obstacles(polygons, torch.tensor(behaviour["work_spots"], dtype=torch.float64))
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            f.fail(
                f"{where}.work_spots[{i}]", f"{list(spots[i].params[:2])} lies inside an obstacle"
            )
    _free(f, polygons, spawn, f"{where}.spawn")
    _free(f, polygons, goal, f"{where}.goal")
    wps = raw.get("waypoints", [])
    if not isinstance(wps, list):
        f.fail(f"{where}.waypoints", f"expected a list of [x, y], got {wps!r}")
    waypoints = tuple(f.point(p, f"{where}.waypoints[{i}]") for i, p in enumerate(wps))
    if waypoints:
        bad = inside_obstacles(polygons, torch.tensor(waypoints, dtype=torch.float64))
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            f.fail(f"{where}.waypoints[{i}]", f"{list(waypoints[i])} lies inside an obstacle")
    weight = f.number(raw.get("weight", 1.0), f"{where}.weight")
    if not weight > 0:
        f.fail(f"{where}.weight", f"expected > 0, got {weight}")
    return Route(spawn, goal, waypoints, weight, **behaviour)


# --------------------------------------------------------------------------------------
# tensors
# --------------------------------------------------------------------------------------


def _tensors(layout: Layout, dtype, device) -> LayoutTensors:
    like = dict(dtype=dtype, device=device)
    p = len(layout.polygons)
    v = max([len(poly) for poly in layout.polygons] + [0])
    vertices = torch.zeros((p, v, 2), **like)
    vertex_mask = torch.zeros((p, v), dtype=torch.bool, device=device)
    for i, poly in enumerate(layout.polygons):
        vertices[i, : len(poly)] = torch.tensor(poly, **like)
        vertex_mask[i, : len(poly)] = True
    kind = torch.tensor(
        [OBSTACLE_KINDS.index(k) for k in layout.kinds], dtype=torch.long, device=device
    )

    rows, roles = [], []

    def add(regions, role):
        for r in regions:
            params = list(r.params) + [0.0] * (4 - len(r.params))
            rows.append([float(RECT if r.kind == "rect" else CIRCLE), *params])
            roles.append((role, r.area))

    add(layout.robot_start, 0)
    add(layout.robot_goal, 1)
    route_type, route_weight, waypoints = [], [], []
    for type_name, type_routes in layout.routes.items():
        for route in type_routes:
            q = len(route_type)
            add(route.spawn, 2 + 2 * q)
            add(route.goal, 3 + 2 * q)
            route_type.append(WORKER_TYPE_NAMES.index(type_name))
            route_weight.append(route.weight)
            waypoints.append(route.waypoints)
    w = max([len(x) for x in waypoints] + [0])
    wp = torch.zeros((len(waypoints), w, 2), **like)
    for q, x in enumerate(waypoints):
        if x:
            wp[q, : len(x)] = torch.tensor(x, **like)
    return LayoutTensors(
        obstacles=layout.obstacles(dtype, device),
        vertices=vertices,
        vertex_mask=vertex_mask,
        kind=kind,
        regions=torch.tensor(rows, **like).reshape(-1, 5),
        region_area=torch.tensor([a for _, a in roles], **like),
        region_role=torch.tensor([r for r, _ in roles], dtype=torch.long, device=device),
        route_type=torch.tensor(route_type, dtype=torch.long, device=device),
        route_weight=torch.tensor(route_weight, **like),
        waypoints=wp,
        waypoint_count=torch.tensor([len(x) for x in waypoints], dtype=torch.long, device=device),
    )


# --------------------------------------------------------------------------------------
# layout specs named in other files (curricula, crowd files) and compared
# --------------------------------------------------------------------------------------

__all__ += ["layout_beside", "same_layout"]


def layout_beside(value, source: str | PathLike) -> str:
    """A layout spec named inside the file ``source`` (a curriculum, a crowd file): a
    shipped name as is; a relative path to a file beside ``source`` as that file's
    absolute path (so it reads from any directory); else ``value`` for
    :func:`load_layout` to find (the working directory, then the package's).

    Raises:
        ValueError: ``value`` is not a non-empty string.
    """
    if isinstance(value, PathLike):
        value = str(value)
    if not isinstance(value, str) or not value:
        raise ValueError(f"expected a layout name or a TOML path, got {value!r}")
    if value in available_layouts() or Path(value).is_absolute():
        return value
    beside = Path(source).parent / value
    return str(beside.resolve()) if beside.is_file() else value


def same_layout(a, b) -> bool:
    """Whether two layout specs (names, paths or :class:`Layout` s) name the same file
    (``"corridor"`` and ``"layouts/corridor.toml"`` do). An invalid spec raises as
    :func:`load_layout` does."""
    if a == b:
        return True
    return Path(load_layout(a).source).resolve() == Path(load_layout(b).source).resolve()
