"""The ``[[equipment]]`` tables of a layout file: moving equipment on waypoint loops.

```toml
[[equipment]]                     # a vehicle driving a closed loop at constant speed,
kind = "forklift"                 # yielding to no one: forklift, excavator, loader,
radius = 0.6                      # truck or vehicle; radius (m), speed (m/s)
speed = 0.8
route = [[-3.0, -2.0], [3.0, -2.0], [3.0, 2.0], [-3.0, 2.0]]   # last back to first
start_offset = 0.0                # optional: metres along the loop at time 0, plus
random_start = true               # (default) a uniform offset drawn per episode seed
name = "forklift"                 # optional
```

A route must keep the vehicle's disc inside the layout's bounds and clear of its
obstacles; each error names the file and the field (``site.toml: equipment[0].route[1]:
...``). :mod:`casn_marl.layouts` reads the tables with :func:`parse_equipment`; the world
drives them (:mod:`casn_marl.world.equipment`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["EQUIPMENT_KINDS", "Equipment", "parse_equipment"]

#: What a vehicle may be (for drawing and the docs; the world treats them alike).
EQUIPMENT_KINDS = ("forklift", "excavator", "loader", "truck", "vehicle")
_EQUIPMENT_KEYS = ("kind", "name", "radius", "speed", "route", "start_offset", "random_start")
#: The largest vehicle radius (m) and speed (m/s) a layout may give (the config's LIMITS).
_EQUIPMENT_RADIUS, _EQUIPMENT_SPEED = 10.0, 10.0
#: The spacing (m) of the points at which a route is checked clear of the obstacles.
_ROUTE_PROBE = 0.02


@dataclass(frozen=True)
class Equipment:
    """A scripted vehicle: it drives its closed ``route`` (``route[-1]`` back to
    ``route[0]``) at a constant ``speed`` (m/s) and yields to no one.

    Attributes:
        kind: one of :data:`EQUIPMENT_KINDS` (for drawing and the docs).
        radius: its disc (m). speed: m/s along the loop.
        route: the loop's waypoints ``((x, y), ...)``, at least two (two: back and forth).
        start_offset: metres along the loop from ``route[0]`` where it is at time 0.
        random_start: add a uniform offset in ``[0, loop_length)`` drawn per episode seed.
        name: optional label.
    """

    kind: str
    radius: float
    speed: float
    route: tuple[tuple[float, float], ...]
    start_offset: float = 0.0
    random_start: bool = True
    name: str = ""

    @property
    def loop_length(self) -> float:
        """The closed loop's length (m)."""
        n = len(self.route)
        return sum(math.dist(self.route[i], self.route[(i + 1) % n]) for i in range(n))


def parse_equipment(f, raw, polygons, bounds) -> tuple[Equipment, ...]:
    """The ``[[equipment]]`` tables, validated (each error names ``equipment[i].<field>``)."""
    if not isinstance(raw, list):
        f.fail("equipment", "expected [[equipment]] tables")
    return tuple(_vehicle(f, e, polygons, bounds, f"equipment[{i}]") for i, e in enumerate(raw))


def _vehicle(f, raw, polygons, bounds, where: str) -> Equipment:
    f.keys(raw, _EQUIPMENT_KEYS, where)
    for key in ("radius", "speed", "route"):
        if key not in raw:
            f.fail(f"{where}.{key}", "missing")
    kind = f.string(raw.get("kind", "vehicle"), f"{where}.kind")
    if kind not in EQUIPMENT_KINDS:
        f.fail(f"{where}.kind", f"unknown {kind!r}; choose one of {list(EQUIPMENT_KINDS)}")
    name = f.string(raw.get("name", ""), f"{where}.name")
    radius = f.number(raw["radius"], f"{where}.radius")
    if not 0 < radius <= _EQUIPMENT_RADIUS:
        f.fail(
            f"{where}.radius", f"expected a radius in (0, {_EQUIPMENT_RADIUS:g}] m, got {radius}"
        )
    speed = f.number(raw["speed"], f"{where}.speed")
    if not 0 < speed <= _EQUIPMENT_SPEED:
        f.fail(f"{where}.speed", f"expected a speed in (0, {_EQUIPMENT_SPEED:g}] m/s, got {speed}")
    route = raw["route"]
    if not isinstance(route, list) or len(route) < 2:
        f.fail(f"{where}.route", f"expected a list of at least 2 [x, y] points, got {route!r}")
    route = tuple(f.point(p, f"{where}.route[{i}]") for i, p in enumerate(route))
    n = len(route)
    for i in range(n):
        if route[i] == route[(i + 1) % n]:
            f.fail(f"{where}.route", f"points {i} and {(i + 1) % n} coincide")
    if bounds is not None:
        x0, y0, x1, y1 = bounds
        for i, (x, y) in enumerate(route):
            if not (x0 + radius <= x <= x1 - radius and y0 + radius <= y <= y1 - radius):
                f.fail(
                    f"{where}.route[{i}]",
                    f"{[x, y]}: a vehicle of radius {radius} m leaves the bounds {list(bounds)}",
                )
    if polygons:
        _route_clear(f, route, radius, polygons, f"{where}.route")
    offset = f.number(raw.get("start_offset", 0.0), f"{where}.start_offset")
    random_start = raw.get("random_start", True)
    if not isinstance(random_start, bool):
        f.fail(f"{where}.random_start", f"expected true or false, got {random_start!r}")
    return Equipment(kind, radius, speed, route, offset, random_start, name)


def _route_clear(f, route, radius: float, polygons, where: str) -> None:
    """Fail unless a disc of ``radius`` driving the closed ``route`` clears ``polygons``
    (checked at points every ``_ROUTE_PROBE`` m along each leg)."""
    from .layouts import Layout, clearance  # late: layouts imports this module

    t = Layout(name="route", polygons=tuple(polygons)).tensors(torch.float64)
    n = len(route)
    for i in range(n):
        a, b = route[i], route[(i + 1) % n]
        count = max(2, math.ceil(math.dist(a, b) / _ROUTE_PROBE) + 1)
        s = torch.linspace(0.0, 1.0, count, dtype=torch.float64)[:, None]
        pts = (
            torch.tensor(a, dtype=torch.float64) * (1 - s)
            + torch.tensor(b, dtype=torch.float64) * s
        )
        gap = clearance(t, pts)
        if bool((gap <= radius).any()):
            k = int((gap <= radius).nonzero()[0])
            at = [round(v, 3) for v in pts[k].tolist()]
            f.fail(
                f"{where}[{i}]",
                f"the leg to point {(i + 1) % n} passes {float(gap[k]):.3f} m from an obstacle "
                f"at {at}, within the vehicle's radius {radius} m",
            )
