"""The batched half of RVO2's obstacle model: obstacle neighbours and obstacle ORCA lines.

:func:`obstacle_lines` (per step) is RVO2's ``computeObstacleNeighbors`` (edges within
``time_horizon_obst * max_speed + radius`` with the agent on their right, sorted by
distance, ties in the kd-tree's visiting order) and the obstacle half of
``Agent::computeNewVelocity``: one ORCA line per neighbour edge unless an earlier line
"already covers" it. Only the lines RVO2 pushes are made, and they come packed: a row's
``j``-th pushed line in slot ``j`` of ``[K_o, 4, M]`` (slot-major as in
:mod:`casn_marl.orca`), with a ``[K_o, M]`` mask. It works on an
:class:`~casn_marl.orca_obstacles.ObstacleSet` (built by
:func:`~casn_marl.orca_obstacles.build_obstacles`) and is re-exported there.

The bits are those of the straightforward formulation (every candidate edge's line, then
RVO2's sequential test), which ``tests/orca_obstacles_reference.py`` keeps and the tests
pin: every value is computed by the same elementwise operations on the same inputs, only
fewer of them.

One departure from RVO2, measure-zero: RVO2 skips the far side of a kd-tree node whose
split line is out of range, and tests an edge's line distance before its segment
distance; here every edge is tested by both, so only an edge whose distance rounds across
the range boundary, or one within ``RVO_EPSILON`` of a split line, could be seen
differently.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from .orca import RVO_EPSILON, _sqrt

if TYPE_CHECKING:
    from .orca_obstacles import ObstacleSet

__all__ = ["obstacle_lines"]

# Deepest kd-tree whose visiting-order key the float64 matrix form (_tree_keys) computes
# exactly (3 ** 33 < 2 ** 53); deeper ones take the digits one by one.
_EXACT_DEPTH = 33
# Deepest tree whose order key fits the 29 low bits of a float32 distance widened to float64.
_PACKED_DEPTH = 18
# Deepest tree whose keys (and every partial sum of their matrix product, |x| < 3 ** 15 <
# 2 ** 24) are exact integers in float32: its product then costs half the float64 one.
_FLOAT32_DEPTH = 15
# Up to this many (agent, neighbour edge) pairs, every pair's line is computed in one go.
_LINES_AHEAD = 32768
# The bits of float64 inf: above those of every finite non-negative double.
_INF_BITS = int(torch.tensor(torch.inf, dtype=torch.float64).view(torch.int64))


# --------------------------------------------------------------------------------------
# batched: obstacle neighbours and obstacle ORCA lines
# --------------------------------------------------------------------------------------


def _gather_edges(t: Tensor, idx: Tensor) -> Tensor:
    """``t[b, idx[b, ...]]`` for a per-env table ``t`` ``[B, V, ...]`` and ``idx`` ``[B, ...]``."""
    b, v = t.shape[:2]
    flat = idx.reshape(b, -1)
    out = torch.gather(t.reshape(b, v, -1), 1, flat[..., None].expand(-1, -1, t[0, 0].numel()))
    return out.reshape(*idx.shape, *t.shape[2:])


# Per-set constants (the edge table, the kd-tree order's matrices) of the last few sets:
# a set reused from step to step (a layout's, or a world's per-env rows) is read once, not
# per call. An entry is found by its tensors' storage and layout and kept while their
# values are those it was made of (compared each call, since a write through a numpy view
# leaves a tensor's version counter as it was).
_CONSTANTS: dict = {}
_CONSTANTS_KEPT = 8


def _per_set(name: str, tensors: tuple, make):
    """``make()``, cached for ``tensors`` (same storage, layout and values)."""
    key = (name, *((t.data_ptr(), t.shape, t.stride(), t.dtype, t.device) for t in tensors))
    hit = _CONSTANTS.get(key)
    if hit is not None and all(map(torch.equal, hit[0], tensors)):
        return hit[1]
    if hit is None and len(_CONSTANTS) >= _CONSTANTS_KEPT:
        del _CONSTANTS[next(iter(_CONSTANTS))]
    value = make()
    _CONSTANTS[key] = (tuple(t.clone() for t in tensors), value)
    return value


def _shared(obst: ObstacleSet) -> ObstacleSet:
    """The batch-1 set ``obst`` broadcasts, if it is one (then a table of it is ``B``
    times smaller), else ``obst``."""
    if obst.batch_size > 1 and all(t.stride(0) == 0 for t in obst):
        return type(obst)(*(t[:1] for t in obst))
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
    ``(base [B', V], weights [B', V(node), V(edge)])``, float64 (float32 for a tree at most
    ``_FLOAT32_DEPTH`` deep), with ``B'`` 1 for a set shared by every env (a broadcast
    batch-1 set), else ``B``.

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
    if d <= _FLOAT32_DEPTH:  # the same integers
        return c.sum(-1).float(), weights.float()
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
    near_left = near_left.to(weights.dtype)
    if weights.shape[0] == 1:
        key = near_left.reshape(b * n, v) @ weights[0] + base
    else:
        key = torch.bmm(near_left, weights) + base[:, None]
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
    before, beyond = r < 0.0, r > 1.0
    ex = torch.where(before, dx1, torch.where(beyond, x - p2x, x - (p1x + r * ovx)))
    ey = torch.where(before, dy1, torch.where(beyond, y - p2y, y - (p1y + r * ovy)))
    dist_sq = ex * ex + ey * ey
    rs = range_sq[..., None]
    seen = obst.valid[:, None] & active[..., None] & (agent_left < 0.0)
    seen = seen & (dist_sq_line < rs) & (dist_sq < rs)
    k_o = int(seen.sum(-1).max()) if seen.numel() else 0
    order = _tree_order(obst, agent_left >= 0.0)
    if dist_sq.dtype == torch.float32 and obst.path_node.shape[-1] <= _PACKED_DEPTH:
        # One sort on (distance, visiting order): a float32 widened to float64 has 29 zero
        # low bits, the order key (below 3 ** 18 < 2 ** 29) goes there, and non-negative
        # doubles order as their bits (sorted as int64, faster; unseen edges last, as inf:
        # the keys of seen edges are distinct, so the order of the seen ones is the one).
        bits = dist_sq.double().view(torch.int64) | order
        key = torch.where(seen, bits, _INF_BITS)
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
    """The obstacle ORCA lines RVO2 pushes for every agent, in its order.

    Args:
        obst: an :class:`~casn_marl.orca_obstacles.ObstacleSet` of batch ``B`` (or 1,
            broadcast).
        positions, velocities: ``[B, N, 2]``.
        radii, max_speeds: ``[B, N]``.
        active: ``[B, N]`` bool; inactive agents get no lines.
        time_horizon_obst: RVO2 ``timeHorizonObst`` (s), > 0.

    Returns:
        ``(lines [K_o, 4, M], pushed [K_o, M], num_neighbors [B, N])`` with ``M = B * N``:
        direction x, y and point x, y of each row's pushed lines in its first slots (zero
        beyond), which slots hold one (``K_o``: the most any row has), and the count of
        obstacle neighbours (RVO2's ``getAgentNumObstacleNeighbors``).
    """
    b, n, _ = positions.shape
    m = b * n
    dtype = positions.dtype
    obst = obst.expand(b)
    th = float(torch.tensor(time_horizon_obst, dtype=dtype))
    inv_th = float(1.0 / torch.tensor(th, dtype=dtype))  # RVO2: 1.0F / timeHorizonObst_
    rng = th * max_speeds + radii  # RVO2: timeHorizonObst_ * maxSpeed_ + radius_
    px, py = positions.unbind(-1)
    if m == 0:  # no agent: no neighbour, no line
        none = torch.zeros((0, m), dtype=torch.bool, device=positions.device)
        return positions.new_zeros((0, 4, m)), none, active.new_zeros((b, n), dtype=torch.long)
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
