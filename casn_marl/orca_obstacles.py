"""Static polygon obstacles for the batched ORCA, with RVO2's obstacle model.

Two halves:

* :func:`build_obstacles` (host side, once per layout): RVO2's ``RVOSimulator::addObstacle``
  (vertex rings with a convex flag, next/previous vertex and unit direction) and
  ``KdTree::buildObstacleTree``, which **splits** edges that straddle a split line, in the
  working dtype's arithmetic, so the split vertices have RVO2's bits. It records where
  every edge sits in that tree: RVO2 visits the edges in tree order and keeps equally
  distant ones (common: the two edges of a corner) in visiting order.
* :func:`obstacle_lines` (batched, per step): RVO2's ``computeObstacleNeighbors`` (edges
  within ``time_horizon_obst * max_speed + radius`` with the agent on their right, sorted
  by distance) and the obstacle half of ``Agent::computeNewVelocity``: one ORCA line per
  neighbour edge unless an earlier line "already covers" it. Lines are ``[K_o, 4, M]``,
  slot-major as in :mod:`casn_marl.orca`, with a ``[K_o, M]`` mask of the lines RVO2 pushes.

:func:`lp3_with_obstacles` is ``linearProgram3`` with the first ``K_o`` lines hard.
Obstacle sets are per env, of varying size, padded and masked (:class:`ObstacleSet`).

One departure, measure-zero: RVO2 skips the far side of a kd-tree node whose split line
is out of range, and tests an edge's line distance before its segment distance; here
every edge is tested by both, so only an edge whose distance rounds across the range
boundary, or one within ``RVO_EPSILON`` of a split line, could be seen differently.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from .orca import RVO_EPSILON, _lp3, _sqrt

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

# Base-3 digits of a tree-order key (left subtree, node, right subtree) that fit in int64,
# and that its float64 matrix form (_tree_keys) computes exactly.
_MAX_DEPTH = 39
_EXACT_DEPTH = 33
# Deepest tree whose order key fits the 29 low bits of a float32 distance widened to float64.
_PACKED_DEPTH = 18
# Up to this many (agent, neighbour edge) pairs, every pair's line is computed in one go.
_LINES_AHEAD = 32768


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
# batched: obstacle neighbours and obstacle ORCA lines
# --------------------------------------------------------------------------------------


def _gather_edges(t: Tensor, idx: Tensor) -> Tensor:
    """``t[b, idx[b, ...]]`` for a per-env table ``t`` ``[B, V, ...]`` and ``idx`` ``[B, ...]``."""
    b, v = t.shape[:2]
    flat = idx.reshape(b, -1)
    out = torch.gather(t.reshape(b, v, -1), 1, flat[..., None].expand(-1, -1, t[0, 0].numel()))
    return out.reshape(*idx.shape, *t.shape[2:])


# Per-set constants (the edge table, the kd-tree order's matrices) of the last few sets,
# keyed by their tensors' storage, layout and version: a set reused from step to step (a
# layout's, or a world's per-env rows written in place) is read once, not per call.
_CONSTANTS: dict = {}
_CONSTANTS_KEPT = 8


def _per_set(name: str, tensors: tuple, make):
    """``make()``, cached for ``tensors`` while none of them changes (they are kept
    alive by the cache, so their storage is not reused while cached)."""
    key = (name, *((t.data_ptr(), t.shape, t.stride(), t.dtype, t._version) for t in tensors))
    hit = _CONSTANTS.get(key)
    if hit is None:
        if len(_CONSTANTS) >= _CONSTANTS_KEPT:
            del _CONSTANTS[next(iter(_CONSTANTS))]
        hit = _CONSTANTS[key] = (tensors, make())
    return hit[1]


def _shared(obst: ObstacleSet) -> ObstacleSet:
    """The batch-1 set ``obst`` broadcasts, if it is one (then a table of it is ``B``
    times smaller), else ``obst``."""
    if obst.batch_size > 1 and all(t.stride(0) == 0 for t in obst):
        return ObstacleSet(*(t[:1] for t in obst))
    return obst


def _edge_table(obst: ObstacleSet) -> tuple[Tensor, Tensor]:
    """Per edge what its line needs: p1, p2, the directions of p1, p2 and p1's previous,
    the convexity of p1 and p2 (1 or 0), as rows ``[B' * V, 12]`` and as contiguous
    planes ``[12, B', 1, V]``, with ``B'`` 1 for a shared set (:func:`_shared`)."""
    obst = _shared(obst)

    def make():
        nxt, dtype = obst.next, obst.point.dtype
        table = torch.cat(
            (
                obst.point, _gather_edges(obst.point, nxt), obst.direction,
                _gather_edges(obst.direction, nxt), _gather_edges(obst.direction, obst.prev),
                obst.convex[..., None].to(dtype),
                _gather_edges(obst.convex, nxt)[..., None].to(dtype),
            ),
            dim=-1,
        )  # fmt: skip
        b, v, _ = table.shape
        return table.reshape(b * v, 12), table.permute(2, 0, 1).reshape(12, b, 1, v).contiguous()

    return _per_set("edges", (obst.point, obst.next, obst.prev, obst.direction, obst.convex), make)


def _tree_keys(obst: ObstacleSet):
    """RVO2's visiting order of the edges as a linear map of the agent's sides:
    ``(base [B', V], weights [B', V(node), V(edge)])``, float64, with ``B'`` 1 for a set
    shared by every env (a broadcast batch-1 set), else ``B``.

    ``KdTree::queryObstacleTreeRecursive`` visits a node's subtree on the agent's side
    first, then the node, then the other subtree: a base-3 digit per depth of the edge's
    path. The digit is ``c + s * near_left(node)`` (node itself: 1; an edge in its left
    subtree: 2 - 2 near_left; in its right one: 2 near_left), so an agent's key of every
    edge is ``base + near_left @ weights``, in exact integers (below 2 ** 53 for a tree at
    most ``_EXACT_DEPTH`` = 33 deep).
    """
    node, side = obst.path_node, obst.path_side
    if node.shape[0] > 1 and node.stride(0) == 0:  # one set, broadcast to every env
        node, side = node[:1], side[:1]
    return _per_set("tree", (node, side), lambda: _tree_matrices(node, side))


def _tree_matrices(node: Tensor, side: Tensor):
    """:func:`_tree_keys` of ``path_node``, ``path_side`` ``[B', V, D]``."""
    b, v, d = node.shape
    place = 3.0 ** torch.arange(d - 1, -1, -1, device=node.device, dtype=torch.float64)
    c = torch.where(side == 1, 1.0, torch.where(side == 0, 2.0, 0.0)).double() * place
    s = torch.where(side == 0, -2.0, torch.where(side == 2, 2.0, 0.0)).double() * place
    weights = torch.zeros((b, v, v), dtype=torch.float64, device=node.device)
    # weights[b, node[b, e, d], e] += s[b, e, d]
    weights.scatter_add_(1, node.transpose(1, 2), s.transpose(1, 2))
    return c.sum(-1), weights


def _tree_order(obst: ObstacleSet, near_left: Tensor) -> Tensor:
    """``[B, N, V]`` int64 key of RVO2's visiting order of the edges for each agent, from
    ``near_left`` ``[B, N, V]`` (the agent is on the left of, or on, each edge's line)."""
    b, n, v = near_left.shape
    d = obst.path_node.shape[-1]
    if d > _EXACT_DEPTH:  # the digits one by one, in int64
        side_of = torch.gather(near_left, 2, obst.path_node.reshape(b, 1, v * d).expand(b, n, -1))
        near = side_of.reshape(b, n, v, d)
        side = obst.path_side[:, None]
        digit = torch.where(side == 1, 1, 0)
        digit = torch.where((side == 0) & ~near, 2, digit)
        digit = torch.where((side == 2) & near, 2, digit)
        weights = 3 ** torch.arange(d - 1, -1, -1, device=digit.device, dtype=torch.int64)
        return (digit * weights).sum(-1)
    base, weights = _tree_keys(obst)
    if weights.shape[0] == 1:
        key = near_left.reshape(b * n, v).double() @ weights[0] + base
    else:
        key = torch.bmm(near_left.double(), weights) + base[:, None]
    return key.reshape(b, n, v).to(torch.int64)


def _neighbors(obst: ObstacleSet, px, py, active, range_sq):
    """RVO2's ``computeObstacleNeighbors``: ``(idx [B, N, K_o], seen [B, N, K_o])``,
    edges by ascending distance, ties in the kd-tree's visiting order, ``K_o`` the most
    neighbours of any agent."""
    p1x, p1y, p2x, p2y = _edge_table(obst)[1][:4]  # [B', 1, V] each
    x, y = px[..., None], py[..., None]  # [B, N, 1]
    ovx, ovy = p2x - p1x, p2y - p1y
    ov_sq = ovx * ovx + ovy * ovy
    dx1, dy1 = x - p1x, y - p1y  # [B, N, V]
    # queryObstacleTreeRecursive: leftOf(p1, p2, agent) = (p1 - x) * ov.y - (p1 - y) * ov.x
    # (exactly: negation commutes with rounding), the squared distance to the line.
    agent_left = dy1 * ovx - dx1 * ovy
    dist_sq_line = agent_left * agent_left / ov_sq
    # insertObstacleNeighbor: the squared distance to the segment.
    r = (dx1 * ovx + dy1 * ovy) / ov_sq
    ex = torch.where(r < 0.0, dx1, torch.where(r > 1.0, x - p2x, x - (p1x + r * ovx)))
    ey = torch.where(r < 0.0, dy1, torch.where(r > 1.0, y - p2y, y - (p1y + r * ovy)))
    dist_sq = ex * ex + ey * ey
    rs = range_sq[..., None]
    seen = obst.valid[:, None] & active[..., None] & (agent_left < 0.0)
    seen = seen & (dist_sq_line < rs) & (dist_sq < rs)
    k_o = int(seen.sum(-1).max()) if seen.numel() else 0
    order = _tree_order(obst, agent_left >= 0.0)
    if dist_sq.dtype == torch.float32 and obst.path_node.shape[-1] <= _PACKED_DEPTH:
        # One sort on (distance, visiting order): a float32 widened to float64 has 29 zero
        # low bits, the order key (below 3 ** 18 < 2 ** 29) goes there, and non-negative
        # doubles order as their bits.
        bits = dist_sq.double().view(torch.int64) | order
        key = torch.where(seen, bits.view(torch.float64), torch.inf)
        idx = torch.sort(key, dim=-1).indices[..., :k_o]
    else:  # stable sorts: by visiting order, then by distance (unseen edges last)
        by_tree = torch.argsort(order, dim=-1, stable=True)
        key = torch.where(seen, dist_sq, torch.inf).gather(-1, by_tree)
        by_dist = torch.argsort(key, dim=-1, stable=True)[..., :k_o]
        idx = by_tree.gather(-1, by_dist)
    return idx, seen.gather(-1, idx)


def _normalized(x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
    """RVO2's ``normalize``: ``v * (1 / abs(v))``."""
    inv = 1.0 / _sqrt(x * x + y * y)
    return x * inv, y * inv


def _leg(rx, ry, dist_sq, radius, leg, sign: float):
    """A leg direction from a vertex at ``(rx, ry)``: RVO2's left (``sign`` +1) or right
    (-1) rotation of the relative position, divided by ``dist_sq`` as ``v / s``."""
    inv = 1.0 / dist_sq
    if sign > 0:
        return (rx * leg - ry * radius) * inv, (rx * radius + ry * leg) * inv
    return (rx * leg + ry * radius) * inv, (-rx * radius + ry * leg) * inv


def obstacle_lines(
    obst: ObstacleSet,
    positions: Tensor,
    velocities: Tensor,
    radii: Tensor,
    max_speeds: Tensor,
    active: Tensor,
    *,
    time_horizon_obst: float,
):
    """The obstacle ORCA lines of every agent, in RVO2's order.

    Args:
        obst: an :class:`ObstacleSet` of batch ``B`` (or 1, broadcast).
        positions, velocities: ``[B, N, 2]``.
        radii, max_speeds: ``[B, N]``.
        active: ``[B, N]`` bool; inactive agents get no lines.
        time_horizon_obst: RVO2 ``timeHorizonObst`` (s), > 0.

    Returns:
        ``(lines [K_o, 4, M], pushed [K_o, M], num_neighbors [B, N])`` with ``M = B * N``:
        direction x, y and point x, y of each line, whether RVO2 pushes it, and the count
        of obstacle neighbours (RVO2's ``getAgentNumObstacleNeighbors``).
    """
    b, n, _ = positions.shape
    m = b * n
    dtype = positions.dtype
    obst = obst.expand(b)
    th = float(torch.tensor(time_horizon_obst, dtype=dtype))
    inv_th = float(1.0 / torch.tensor(th, dtype=dtype))  # RVO2: 1.0F / timeHorizonObst_
    rng = th * max_speeds + radii  # RVO2: timeHorizonObst_ * maxSpeed_ + radius_
    px, py = positions.unbind(-1)
    idx, seen = _neighbors(obst, px, py, active, rng * rng)
    k_o = idx.shape[-1]
    num_neighbors = seen.sum(-1)
    if k_o == 0:
        empty = positions.new_zeros((0, 4, m))
        return empty, torch.zeros((0, m), dtype=torch.bool, device=positions.device), num_neighbors

    table, planes = _edge_table(obst)
    per_env, v = planes.shape[1], planes.shape[-1]
    x, y = px.reshape(m), py.reshape(m)
    r = radii.reshape(m)
    agent = torch.stack((x, y, *velocities.reshape(m, 2).unbind(-1), r, inv_th * r))  # [6, M]
    # Every (row, neighbour) pair, by row and then in RVO2's order: its edge's row of the
    # table and, for the "already covered" test, both vertices as RVO2 reads them there.
    pair_row, pair_slot = torch.nonzero(seen.reshape(m, k_o), as_tuple=True)
    pair_edge = idx.reshape(m, k_o)[pair_row, pair_slot]
    if per_env > 1:
        pair_edge = pair_edge + pair_row // n * v
    ends = table[:, :4].index_select(0, pair_edge).t().contiguous()  # [4, P]
    here = agent[:2].index_select(1, pair_row).repeat(2, 1)
    ends = inv_th * (ends - here)  # RVO2: invTimeHorizonObst * relativePosition

    # RVO2's loop over the neighbours, as rounds: each round takes the line of every row's
    # first undecided edge, then drops it and the row's later edges that this line, if
    # pushed, already covers. A row's pushed lines land in its next free slot, in order.
    # Few pairs: every pair's line at once (fewer calls); many: each round's only (less
    # work: most edges are covered). The lines are elementwise: the same bits either way.
    ahead = pair_row.numel() <= _LINES_AHEAD
    if ahead:
        line = _edge_line(
            table.index_select(0, pair_edge).t(), agent.index_select(1, pair_row), inv_th
        )
        ends = torch.cat((ends, torch.stack(line[:4]), line[4][None].to(dtype)))  # [9, P]
    lines = positions.new_zeros((k_o, 4, m))
    pushed = torch.zeros((k_o, m), dtype=torch.bool, device=positions.device)
    count = torch.zeros(m, dtype=torch.long, device=positions.device)
    while pair_row.numel():
        first = torch.ones_like(pair_row, dtype=torch.bool)
        first[1:] = pair_row[1:] != pair_row[:-1]
        heads = torch.nonzero(first).squeeze(1)
        rows = pair_row.index_select(0, heads)
        ag = agent.index_select(1, rows)
        if ahead:
            dx, dy, qx, qy, push = ends[4:].index_select(1, heads).unbind(0)
            push = push > 0.0
        else:
            e = table.index_select(0, pair_edge.index_select(0, heads)).t()  # [12, R]
            dx, dy, qx, qy, push = _edge_line(e, ag, inv_th)
        # RVO2: det(invTimeHorizonObst * relativePosition - line.point, line.direction)
        #       - invTimeHorizonObst * radius_ >= -RVO_EPSILON, for both vertices.
        own = torch.cumsum(first, 0) - 1  # each pair's head
        line = torch.stack((dx, dy, qx, qy, ag[5], push.to(dtype))).index_select(1, own)
        ldx, ldy, lqx, lqy, r_th, lpush = line.unbind(0)
        beyond = ((ends[0:4:2] - lqx) * ldy - (ends[1:4:2] - lqy) * ldx) - r_th >= -RVO_EPSILON
        rest = torch.nonzero(~(first | ((lpush > 0.0) & beyond[0] & beyond[1]))).squeeze(1)
        got = torch.nonzero(push).squeeze(1)
        if got.numel():
            at = rows.index_select(0, got)
            slot = count.index_select(0, at)
            new = torch.stack((dx, dy, qx, qy), 1).index_select(0, got)
            lines.permute(0, 2, 1).index_put_((slot, at), new)
            pushed.index_put_((slot, at), torch.ones_like(slot, dtype=torch.bool))
            count.index_add_(0, at, torch.ones_like(slot))
        pair_row, pair_edge = pair_row.index_select(0, rest), pair_edge.index_select(0, rest)
        ends = ends.index_select(1, rest)
    p = int(count.max())
    return lines[:p], pushed[:p], num_neighbors


def _edge_line(e: Tensor, agent: Tensor, inv_th: float):
    """One obstacle ORCA line per row: RVO2's ``computeNewVelocity`` for an edge that no
    earlier line covers.

    Args:
        e: ``[12, R]`` the edge's p1, p2, directions at p1, p2 and before p1, convexity of
            p1 and p2 (1 or 0).
        agent: ``[6, R]`` position, velocity, radius and ``inv_th * radius``.
        inv_th: ``1 / time_horizon_obst`` rounded as RVO2 does.

    Returns:
        ``(dx, dy, qx, qy, push)``, ``[R]`` each: the line, and whether RVO2 pushes it.
    """
    p1x, p1y, p2x, p2y, d1x, d1y, d2x, d2y, dpx, dpy, c1, c2 = e.unbind(0)
    c1, c2 = c1 > 0.0, c2 > 0.0
    x, y, vx, vy, r, r_inv = agent.unbind(0)
    dtype = e.dtype

    rel1x, rel1y = p1x - x, p1y - y
    rel2x, rel2y = p2x - x, p2y - y
    dist_sq1 = rel1x * rel1x + rel1y * rel1y
    dist_sq2 = rel2x * rel2x + rel2y * rel2y
    radius_sq = r * r
    ovx, ovy = p2x - p1x, p2y - p1y
    s = ((-rel1x) * ovx + (-rel1y) * ovy) / (ovx * ovx + ovy * ovy)
    lx, ly = -rel1x - s * ovx, -rel1y - s * ovy
    dist_sq_line = lx * lx + ly * ly

    # Collisions: with the left vertex, the right vertex, the segment (RVO2's order).
    hit1 = (s < 0.0) & (dist_sq1 <= radius_sq)
    hit2 = ~hit1 & (s > 1.0) & (dist_sq2 <= radius_sq)
    hit_seg = ~hit1 & ~hit2 & (s >= 0.0) & (s <= 1.0) & (dist_sq_line <= radius_sq)
    hit = hit1 | hit2 | hit_seg
    # Rare cases (a collision, an oblique view) are computed only when a row has them:
    # a select on an all-False mask is its other operand, so the bits are the same.
    any_hit = bool(hit.any())
    if any_hit:
        n1x, n1y = _normalized(-rel1y, rel1x)
        n2x, n2y = _normalized(-rel2y, rel2x)
        hit_dx = torch.where(hit1, n1x, torch.where(hit2, n2x, -d1x))
        hit_dy = torch.where(hit1, n1y, torch.where(hit2, n2y, -d1y))
        hit_push = torch.where(
            hit1, c1, torch.where(hit2, c2 & (rel2x * d2y - rel2y * d2x >= 0.0), True)
        )

    # No collision: legs. Viewed obliquely, both legs come from one vertex.
    oblique1 = ~hit & (s < 0.0) & (dist_sq_line <= radius_sq)
    oblique2 = ~hit & ~oblique1 & (s > 1.0) & (dist_sq_line <= radius_sq)
    same = oblique1 | oblique2
    any_same = bool(same.any())
    leg1 = _sqrt(dist_sq1 - radius_sq)  # NaN where unused (inside the disc)
    leg2 = _sqrt(dist_sq2 - radius_sq)
    l1x, l1y = _leg(rel1x, rel1y, dist_sq1, r, leg1, 1.0)
    r2x, r2y = _leg(rel2x, rel2y, dist_sq2, r, leg2, -1.0)
    if not any_same:  # left leg from p1, right leg from p2
        left_x, left_y = torch.where(c1, l1x, -d1x), torch.where(c1, l1y, -d1y)
        right_x, right_y = torch.where(c2, r2x, d1x), torch.where(c2, r2y, d1y)
        a_x, a_y, b_x, b_y, a_convex, b_convex = p1x, p1y, p2x, p2y, c1, c2
        a_dx, a_dy, b_dx, b_dy, pv_x, pv_y = d1x, d1y, d2x, d2y, dpx, dpy
    else:
        left_x, left_y, right_x, right_y, a_x, a_y, b_x, b_y = _oblique(
            oblique1, oblique2, c1, c2, p1x, p1y, p2x, p2y, d1x, d1y,
            l1x, l1y, _leg(rel1x, rel1y, dist_sq1, r, leg1, -1.0), r2x, r2y,
            _leg(rel2x, rel2y, dist_sq2, r, leg2, 1.0),
        )  # fmt: skip
        a_convex = torch.where(oblique2, c2, c1)
        b_convex = torch.where(oblique1, c1, c2)
        a_dx, a_dy = torch.where(oblique2, d2x, d1x), torch.where(oblique2, d2y, d1y)
        b_dx, b_dy = torch.where(oblique1, d1x, d2x), torch.where(oblique1, d1y, d2y)
        # obstacle1->previous_: after obstacle1 = obstacle2 it is the original obstacle1.
        pv_x, pv_y = torch.where(oblique2, d1x, dpx), torch.where(oblique2, d1y, dpy)
        skip = (oblique1 & ~c1) | (oblique2 & ~c2)  # a non-convex vertex: no line

    # Legs never point into a neighbouring edge at a convex vertex: take its cut-off line.
    left_foreign = a_convex & (left_x * (-pv_y) - left_y * (-pv_x) >= 0.0)
    left_x, left_y = (
        torch.where(left_foreign, -pv_x, left_x),
        torch.where(left_foreign, -pv_y, left_y),
    )
    right_foreign = b_convex & (right_x * b_dy - right_y * b_dx <= 0.0)
    right_x, right_y = (
        torch.where(right_foreign, b_dx, right_x),
        torch.where(right_foreign, b_dy, right_y),
    )

    lcx, lcy = inv_th * (a_x - x), inv_th * (a_y - y)  # cut-off centres
    rcx, rcy = inv_th * (b_x - x), inv_th * (b_y - y)
    cvx, cvy = rcx - lcx, rcy - lcy
    wlx, wly = vx - lcx, vy - lcy
    wrx, wry = vx - rcx, vy - rcy
    t = (wlx * cvx + wly * cvy) / (cvx * cvx + cvy * cvy)
    t_left = wlx * left_x + wly * left_y
    t_right = wrx * right_x + wry * right_y
    on_left_circle = (t < 0.0) & (t_left < 0.0)
    if any_same:
        t = torch.where(same, 0.5, t)
        on_left_circle = ((t < 0.0) & (t_left < 0.0)) | (same & (t_left < 0.0) & (t_right < 0.0))
    on_right_circle = ~on_left_circle & (t > 1.0) & (t_right < 0.0)
    ulx, uly = _normalized(wlx, wly)
    urx, ury = _normalized(wrx, wry)

    inf = torch.tensor(torch.inf, dtype=dtype)
    ccx, ccy = vx - (lcx + t * cvx), vy - (lcy + t * cvy)
    off_cut = (t < 0.0) | (t > 1.0)
    dsq_cut = torch.where(off_cut | same if any_same else off_cut, inf, ccx * ccx + ccy * ccy)
    clx, cly = vx - (lcx + t_left * left_x), vy - (lcy + t_left * left_y)
    dsq_left = torch.where(t_left < 0.0, inf, clx * clx + cly * cly)
    crx, cry = vx - (rcx + t_right * right_x), vy - (rcy + t_right * right_y)
    dsq_right = torch.where(t_right < 0.0, inf, crx * crx + cry * cry)
    on_cut = (dsq_cut <= dsq_left) & (dsq_cut <= dsq_right)
    on_left = ~on_cut & (dsq_left <= dsq_right)
    on_right = ~on_cut & ~on_left
    # The line's direction and its base point (a cut-off centre) by case.
    dir_x = torch.where(on_cut, -a_dx, torch.where(on_left, left_x, -right_x))
    dir_y = torch.where(on_cut, -a_dy, torch.where(on_left, left_y, -right_y))
    base_x = torch.where(on_right, rcx, lcx)
    base_y = torch.where(on_right, rcy, lcy)
    leg_pt_x, leg_pt_y = base_x + r_inv * (-dir_y), base_y + r_inv * dir_x
    circle = on_left_circle | on_right_circle
    uwx = torch.where(on_left_circle, ulx, urx)
    uwy = torch.where(on_left_circle, uly, ury)
    cbx = torch.where(on_left_circle, lcx, rcx)
    cby = torch.where(on_left_circle, lcy, rcy)
    leg_push = circle | on_cut | (on_left & ~left_foreign) | (on_right & ~right_foreign)

    dx = torch.where(circle, uwy, dir_x)
    dy = torch.where(circle, -uwx, dir_y)
    qx = torch.where(circle, cbx + r_inv * uwx, leg_pt_x)
    qy = torch.where(circle, cby + r_inv * uwy, leg_pt_y)
    push = ~skip & leg_push if any_same else leg_push
    if any_hit:
        zero = torch.zeros((), dtype=dtype)
        dx, dy = torch.where(hit, hit_dx, dx), torch.where(hit, hit_dy, dy)
        qx, qy = torch.where(hit, zero, qx), torch.where(hit, zero, qy)
        push = torch.where(hit, hit_push, push)
    # Unused branches may hold NaN (no line is made of them).
    return dx, dy, qx, qy, push


def _oblique(o1, o2, c1, c2, p1x, p1y, p2x, p2y, d1x, d1y, l1x, l1y, r1, r2x, r2y, l2):
    """The legs and cut-off vertices where some rows view the edge obliquely (``o1``: from
    beyond p1, ``o2``: beyond p2; both legs then come from that vertex, RVO2's
    ``obstacle2 = obstacle1`` or the reverse): ``(left x, y, right x, y, a x, y, b x, y)``."""
    (r1x, r1y), (l2x, l2y) = r1, l2
    return (
        torch.where(o2, l2x, torch.where(o1 | c1, l1x, -d1x)),
        torch.where(o2, l2y, torch.where(o1 | c1, l1y, -d1y)),
        torch.where(o1, r1x, torch.where(o2 | c2, r2x, d1x)),
        torch.where(o1, r1y, torch.where(o2 | c2, r2y, d1y)),
        torch.where(o2, p2x, p1x), torch.where(o2, p2y, p1y),
        torch.where(o1, p1x, p2x), torch.where(o1, p1y, p2y),
    )  # fmt: skip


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
