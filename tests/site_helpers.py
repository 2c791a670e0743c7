"""Helpers of the site tests: distances to polygon obstacles in float64 (independent of
the library's own clearance code), whole episodes of a world."""

from __future__ import annotations

import torch

from casn_marl.layouts import inside_obstacles


def edge_distance(polygons, pts: torch.Tensor) -> torch.Tensor:
    """``[P]`` distance from ``pts`` ``[P, 2]`` to the nearest edge of the ``polygons``
    (vertex lists; a two-vertex one is a wall segment)."""
    x = pts.double().reshape(-1, 2)
    best = torch.full((x.shape[0],), torch.inf, dtype=torch.float64)
    for poly in polygons:
        a = torch.tensor(poly, dtype=torch.float64)
        b = a.roll(-1, 0)
        d = b - a
        t = (((x[:, None] - a) * d).sum(-1) / (d * d).sum(-1)).clamp(0, 1)
        best = torch.minimum(best, (x[:, None] - (a + t[..., None] * d)).norm(dim=-1).amin(-1))
    return best


def obstacle_gap(polygons, pos: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """``[P]`` gap between discs (``pos [P, 2]``, ``radius [P]``) and the obstacles:
    the edge distance less the radius, the distance negated inside a solid polygon."""
    dist = edge_distance(polygons, pos)
    dist = torch.where(inside_obstacles(polygons, pos.double().reshape(-1, 2)), -dist, dist)
    return dist - radius.double().reshape(-1)


def whole_episodes(world, seeds, steps: int = 110) -> torch.Tensor:
    """Reset ``world`` with ``seeds`` and step it (the robot standing still) until every
    env is done or ``steps`` ran: the workers' positions ``[T, B, N, 2]``."""
    world.reset(seeds)
    stand = torch.zeros(world.batch_size, dtype=torch.int64)
    pos = [world.position.clone()]
    for _ in range(steps):
        if bool(world.done.all()):
            break
        world.step(stand)
        pos.append(world.position.clone())
    return torch.stack(pos)


def in_regions(regions, point) -> bool:
    """Whether ``point`` (x, y) lies in one of a layout's ``regions``
    (:class:`~casn_marl.layouts.Region` boxes and discs)."""
    x, y = point
    for r in regions:
        if r.kind == "rect":
            x0, y0, x1, y1 = r.params
            if x0 <= x <= x1 and y0 <= y <= y1:
                return True
        else:
            cx, cy, rad = r.params
            if (x - cx) ** 2 + (y - cy) ** 2 <= rad * rad:
                return True
    return False
