"""Helpers of the site tests: distances to polygon obstacles in float64 (independent of
the library's own clearance code), whole episodes of a world, two envs side by side."""

from __future__ import annotations

import functools
import re
import tempfile
from pathlib import Path

import torch

from casn_marl.layouts import LAYOUT_DIR, inside_obstacles


@functools.cache
def site_without_equipment() -> str:
    """The path of the shipped ``site`` layout without its moving equipment (a copy in a
    temporary directory): for tests of the workers alone, whom the vehicles would push."""
    text = (LAYOUT_DIR / "site.toml").read_text()
    text, count = re.subn(r"\[\[equipment\]\].*?\n\n", "", text, flags=re.S)
    assert count == 2 and "[[equipment]]" not in text
    path = Path(tempfile.mkdtemp(prefix="casn-site-")) / "site_without_equipment.toml"
    path.write_text(text)
    return str(path)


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


def same_episodes_side_by_side(envs, steps: int, fields) -> float:
    """Step two ``CASNEnv`` s with the same random actions (resets included) and assert,
    after every step, every TensorDict entry and the worlds' ``fields`` equal. Returns the
    share of envs whose episode seed changed (new episodes began)."""
    tds = [env.reset() for env in envs]
    first = envs[0].world.seed.clone()
    for step in range(steps):
        for i, env in enumerate(envs):
            torch.manual_seed(step)
            _, tds[i] = env.step_and_maybe_reset(env.rand_action(tds[i]))
        a, b = (env.world for env in envs)
        for name in fields:
            assert torch.equal(getattr(a, name), getattr(b, name)), (step, name)
        for key in tds[0].keys(True, True):
            assert torch.equal(tds[0][key], tds[1][key]), (step, key)
    return (envs[0].world.seed != first).float().mean().item()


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
