"""Static polygon obstacles for the batched ORCA, with RVO2's obstacle model.

Two halves:

* :func:`build_obstacles` (host side, once per layout): RVO2's ``RVOSimulator::addObstacle``
  (vertex rings with a convex flag, next/previous vertex and unit direction) and
  ``KdTree::buildObstacleTree``, which **splits** edges that straddle a split line, in the
  working dtype's arithmetic, so the split vertices have RVO2's bits. It records where
  every edge sits in that tree: RVO2 visits the edges in tree order and keeps equally
  distant ones (common: the two edges of a corner) in visiting order.
* :func:`obstacle_lines` (batched, per step; in :mod:`casn_marl.orca_obstacle_lines`,
  re-exported here): RVO2's ``computeObstacleNeighbors`` and the obstacle half of
  ``Agent::computeNewVelocity``, the lines RVO2 pushes packed into ``[K_o, 4, M]``.

:func:`lp3_with_obstacles` is ``linearProgram3`` with the first ``K_o`` lines hard.
Obstacle sets are per env, of varying size, padded and masked (:class:`ObstacleSet`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from .orca import RVO_EPSILON, _lp3

__all__ = [
    "ObstacleSet",
    "build_obstacles",
    "shared_polygons",
    "obstacle_lines",
    "lp3_with_obstacles",
    "TIME_HORIZON_OBST",
]

TIME_HORIZON_OBST = 5.0
"""CrowdNav's humans' RVO2 ``timeHorizonObst`` (s)."""

# Base-3 digits of a tree-order key (left subtree, node, right subtree) that fit in int64.
_MAX_DEPTH = 39


class ObstacleSet(NamedTuple):
    """RVO2's processed obstacle vertices of ``B`` environments, padded to ``V`` vertices.

    Vertex ``v`` also names the edge from it to ``next[v]``; vertex ids within an env are
    RVO2's (``add_obstacle`` order, then the split vertices in creation order).

    Attributes:
        point: ``[B, V, 2]`` vertex positions (m).
        next, prev: ``[B, V]`` int64 neighbouring vertex within the ring (self for padding).
        direction: ``[B, V, 2]`` unit direction of the edge from the vertex.
        convex: ``[B, V]`` bool.
        valid: ``[B, V]`` bool, the vertex exists (padding is False).
        path_node: ``[B, V, D]`` int64, the kd-tree node (vertex id) at each depth of the
            edge's path from the root (0 past its depth).
        path_side: ``[B, V, D]`` int64: 0 the edge lies in that node's left subtree, 2 in its
            right one, 1 it is that node, -1 past its depth.
    """

    point: Tensor
    next: Tensor
    prev: Tensor
    direction: Tensor
    convex: Tensor
    valid: Tensor
    path_node: Tensor
    path_side: Tensor

    @property
    def batch_size(self) -> int:
        return self.point.shape[0]

    def expand(self, b: int) -> ObstacleSet:
        """The same set for ``b`` environments (a set of batch 1 broadcast, else itself)."""
        if self.batch_size == b:
            return self
        if self.batch_size != 1:
            raise ValueError(f"obstacles: expected a batch of 1 or {b}, got {self.batch_size}")
        return ObstacleSet(*(t.expand(b, *t.shape[1:]) for t in self))


# --------------------------------------------------------------------------------------
# host side: RVO2's addObstacle and processObstacles, in the working dtype
# --------------------------------------------------------------------------------------


class _Rings:
    """RVO2's obstacle vertex list for one environment (numpy scalars of one dtype)."""

    def __init__(self, f):
        self.f = f
        self.eps = f(RVO_EPSILON)
        self.x: list = []
        self.y: list = []
        self.next: list[int] = []
        self.prev: list[int] = []
        self.dx: list = []
        self.dy: list = []
        self.convex: list[bool] = []
        self.path: dict[int, list[tuple[int, int]]] = {}

    def left_of(self, a: int, b: int, c: int):
        """RVO2's ``leftOf(point[a], point[b], point[c])``: ``det(a - c, b - a)``."""
        x, y = self.x, self.y
        return (x[a] - x[c]) * (y[b] - y[a]) - (y[a] - y[c]) * (x[b] - x[a])

    def add(self, polygon, where: str) -> None:
        """``RVOSimulator::addObstacle``: a ring of at least two vertices."""
        f = self.f
        try:
            pts = [(f(float(p[0])), f(float(p[1]))) for p in polygon]
            if any(len(p) != 2 for p in polygon):
                raise TypeError
        except (TypeError, ValueError, IndexError):
            raise ValueError(f"{where}: expected a sequence of (x, y) vertices") from None
        n = len(pts)
        if n < 2:
            raise ValueError(f"{where}: expected at least 2 vertices, got {n}")
        if not all(np.isfinite(c) for p in pts for c in p):
            raise ValueError(f"{where}: vertices must be finite, got {polygon!r}")
        first = len(self.x)
        for i, (px, py) in enumerate(pts):
            qx, qy = pts[(i + 1) % n]
            ex, ey = qx - px, qy - py
            if ex == 0 and ey == 0:
                raise ValueError(f"{where}: vertices {i} and {(i + 1) % n} coincide")
            inv = f(1.0) / np.sqrt(ex * ex + ey * ey)  # normalize: v * (1 / abs(v))
            self.x.append(px)
            self.y.append(py)
            self.dx.append(ex * inv)
            self.dy.append(ey * inv)
            self.next.append(first + (i + 1) % n)
            self.prev.append(first + (i - 1) % n)
        for i in range(n):
            v = first + i
            self.convex.append(n == 2 or bool(self.left_of(self.prev[v], v, self.next[v]) >= 0))

    def _side(self, i: int, j: int) -> tuple:
        """Where edge ``j`` lies against the line of edge ``i``: its two ``leftOf``."""
        return self.left_of(i, self.next[i], j), self.left_of(i, self.next[i], self.next[j])

    def build(self, ids: list[int], prefix: list[tuple[int, int]]) -> None:
        """``KdTree::buildObstacleTreeRecursive``: pick the most balanced split, split the
        straddling edges (new vertices appended), recurse left then right."""
        if not ids:
            return
        eps = self.eps
        best, min_left, min_right = 0, len(ids), len(ids)
        for i, vi in enumerate(ids):
            left = right = 0
            for j, vj in enumerate(ids):
                if i == j:
                    continue
                j1, j2 = self._side(vi, vj)
                if j1 >= -eps and j2 >= -eps:
                    left += 1
                elif j1 <= eps and j2 <= eps:
                    right += 1
                else:
                    left += 1
                    right += 1
                worst = (max(min_left, min_right), min(min_left, min_right))
                if (max(left, right), min(left, right)) >= worst:
                    break
            worst = (max(min_left, min_right), min(min_left, min_right))
            if (max(left, right), min(left, right)) < worst:
                best, min_left, min_right = i, left, right
        vi = ids[best]
        left_ids: list[int] = []
        right_ids: list[int] = []
        for j, vj in enumerate(ids):
            if j == best:
                continue
            j1, j2 = self._side(vi, vj)
            if j1 >= -eps and j2 >= -eps:
                left_ids.append(vj)
            elif j1 <= eps and j2 <= eps:
                right_ids.append(vj)
            else:
                new = self._split(vi, vj)
                if j1 > 0:
                    left_ids.append(vj)
                    right_ids.append(new)
                else:
                    right_ids.append(vj)
                    left_ids.append(new)
        self.path[vi] = [*prefix, (vi, 1)]
        self.build(left_ids, [*prefix, (vi, 0)])
        self.build(right_ids, [*prefix, (vi, 2)])

    def _split(self, i: int, j: int) -> int:
        """Split edge ``j`` where the line of edge ``i`` crosses it; the new vertex's id."""
        x, y = self.x, self.y
        i2, j2 = self.next[i], self.next[j]
        ax, ay = x[i2] - x[i], y[i2] - y[i]
        t = (ax * (y[j] - y[i]) - ay * (x[j] - x[i])) / (ax * (y[j] - y[j2]) - ay * (x[j] - x[j2]))
        new = len(x)
        x.append(x[j] + t * (x[j2] - x[j]))
        y.append(y[j] + t * (y[j2] - y[j]))
        self.dx.append(self.dx[j])
        self.dy.append(self.dy[j])
        self.next.append(j2)
        self.prev.append(j)
        self.convex.append(True)
        self.next[j] = new
        self.prev[j2] = new
        return new


def build_obstacles(
    layouts: Sequence[Sequence[Sequence[Sequence[float]]]],
    *,
    dtype: torch.dtype = torch.float32,
    device=None,
    name: str = "layouts",
) -> ObstacleSet:
    """RVO2's processed obstacles (``add_obstacle`` each polygon, ``process_obstacles``) of
    ``B`` environments.

    Args:
        layouts: per environment, a list of polygons, each a sequence of ``(x, y)``
            vertices (m): counter-clockwise for a solid polygon (agents stay outside), or two
            vertices for a segment seen from both sides. An env may have none.
        dtype: float32 (RVO2's own arithmetic) or float64.
        device: of the returned tensors.
        name: what error messages call ``layouts``.

    Returns:
        an :class:`ObstacleSet` of batch ``B`` padded to the largest env's vertex count.

    Raises:
        ValueError: a polygon of fewer than two vertices, non-finite or repeated
            consecutive vertices (the message names ``layouts[b][p]``, after ``name``).
    """
    if isinstance(layouts, (str, bytes)) or not isinstance(layouts, Sequence):
        raise ValueError(f"{name}: expected a list (per env) of lists of polygons")
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
    f = np.float32 if dtype == torch.float32 else np.float64
    rings = []
    for b, polygons in enumerate(layouts):
        if isinstance(polygons, (str, bytes)) or not isinstance(polygons, Sequence):
            raise ValueError(f"{name}[{b}]: expected a list of polygons, got {polygons!r}")
        r = _Rings(f)
        for p, polygon in enumerate(polygons):
            r.add(polygon, f"{name}[{b}][{p}]")
        r.build(list(range(len(r.x))), [])
        rings.append(r)
    b = len(rings)
    v = max([len(r.x) for r in rings] + [1])
    d = max([len(p) for r in rings for p in r.path.values()] + [1])
    if d > _MAX_DEPTH:
        raise ValueError(f"{name}: the obstacle tree is {d} deep, more than {_MAX_DEPTH}")
    point = np.zeros((b, v, 2), dtype=f)
    direction = np.zeros((b, v, 2), dtype=f)
    nxt = np.tile(np.arange(v), (b, 1))
    prv = nxt.copy()
    convex = np.zeros((b, v), dtype=bool)
    valid = np.zeros((b, v), dtype=bool)
    path_node = np.zeros((b, v, d), dtype=np.int64)
    path_side = np.full((b, v, d), -1, dtype=np.int64)
    for e, r in enumerate(rings):
        n = len(r.x)
        point[e, :n, 0], point[e, :n, 1] = r.x, r.y
        direction[e, :n, 0], direction[e, :n, 1] = r.dx, r.dy
        nxt[e, :n], prv[e, :n] = r.next, r.prev
        convex[e, :n] = r.convex
        valid[e, :n] = True
        for vert, path in r.path.items():
            path_node[e, vert, : len(path)] = [node for node, _ in path]
            path_side[e, vert, : len(path)] = [side for _, side in path]
    as_t = lambda a: torch.as_tensor(a, device=device)  # noqa: E731
    return ObstacleSet(
        as_t(point), as_t(nxt), as_t(prv), as_t(direction), as_t(convex), as_t(valid),
        as_t(path_node), as_t(path_side),
    )  # fmt: skip


def shared_polygons(obstacles, name: str = "obstacles") -> list[list[tuple[float, float]]]:
    """Polygons shared by every environment (a human policy's ``obstacles=``): a list of
    vertex lists, checked as :func:`build_obstacles` does (errors name ``obstacles[p]``)."""
    if obstacles is None:
        return []
    if isinstance(obstacles, (str, bytes)) or not isinstance(obstacles, Sequence):
        raise ValueError(f"{name}: expected a list of polygons, got {obstacles!r}")
    rings = _Rings(np.float64)
    for p, polygon in enumerate(obstacles):
        rings.add(polygon, f"{name}[{p}]")
    return [[(float(p[0]), float(p[1])) for p in polygon] for polygon in obstacles]


# --------------------------------------------------------------------------------------
# linearProgram3 with hard obstacle lines
# --------------------------------------------------------------------------------------


def lp3_with_obstacles(
    lines: Tensor, valid: Tensor, begin: Tensor, radius: Tensor, res: Tensor, k_obst: int
) -> Tensor:
    """RVO2's ``linearProgram3(lines, numObstLines, beginLine, radius, result)``.

    The first ``k_obst`` line slots are obstacle lines, kept as hard constraints; the agent
    lines are relaxed by the least amount.

    Args:
        lines: ``[K, 4, R]`` lines (obstacle slots first).
        valid: ``[K, R]`` bool.
        begin: ``[R]`` int64, the slot the 2-D program failed on.
        radius: ``[R]`` max speeds.
        res: ``[2, R]`` the 2-D program's result.
        k_obst: obstacle slots.

    Returns:
        ``[2, R]`` results.
    """
    return _lp3(lines, valid, begin, radius, res, k_obst)


# The batched half lives beside this module (it needs only the set's tensors).
from .orca_obstacle_lines import _neighbors, obstacle_lines  # noqa: E402, F401
