"""The obstacle ORCA as it was first written (casn-marl before its speed-up), kept as the
reference the fast path is pinned to bit for bit (tests/world/test_orca_obstacles_fast.py).

Straightforward and vectorised over every (agent, neighbour slot): RVO2's obstacle
neighbours by two stable sorts, every candidate edge's ORCA line, then RVO2's sequential
"already covered" test; ``linearProgram3`` line by line with the obstacle lines hard.
"""

from __future__ import annotations

import torch
from torch import Tensor

from casn_marl.orca import (
    RVO_EPSILON,
    _agent_lines_eager,
    _in_dtype,
    _lp1,
    _lp2_closest,
    _sqrt,
    _violation,
)
from casn_marl.orca_obstacles import ObstacleSet


def _gather_edges(t: Tensor, idx: Tensor) -> Tensor:
    """``t[b, idx[b, ...]]`` for a per-env table ``t`` ``[B, V, ...]`` and ``idx`` ``[B, ...]``."""
    b, v = t.shape[:2]
    flat = idx.reshape(b, -1)
    out = torch.gather(t.reshape(b, v, -1), 1, flat[..., None].expand(-1, -1, t[0, 0].numel()))
    return out.reshape(*idx.shape, *t.shape[2:])


def _tree_order(obst: ObstacleSet, agent_left: Tensor) -> Tensor:
    """``[B, N, V]`` int64 key of RVO2's visiting order of the edges for each agent.

    ``KdTree::queryObstacleTreeRecursive`` visits a node's subtree on the agent's side
    first, then the node, then the other subtree: a base-3 digit per depth.
    """
    b, n, v = agent_left.shape
    d = obst.path_node.shape[-1]
    # [B, N, V * D]: the agent's side of each ancestor of each edge.
    side_of = torch.gather(agent_left, 2, obst.path_node.reshape(b, 1, v * d).expand(b, n, -1))
    near_left = side_of.reshape(b, n, v, d)
    side = obst.path_side[:, None]
    digit = torch.where(side == 1, 1, 0)
    digit = torch.where((side == 0) & ~near_left, 2, digit)
    digit = torch.where((side == 2) & near_left, 2, digit)
    weights = 3 ** torch.arange(d - 1, -1, -1, device=digit.device, dtype=torch.int64)
    return (digit * weights).sum(-1)


def _neighbors(obst: ObstacleSet, px, py, active, range_sq):
    """RVO2's ``computeObstacleNeighbors``: ``(idx [B, N, K_o], seen [B, N, K_o])``,
    edges by ascending distance, ties in the kd-tree's visiting order."""
    p1 = obst.point[:, None]  # [B, 1, V, 2]
    p2 = _gather_edges(obst.point, obst.next)[:, None]
    p1x, p1y, p2x, p2y = p1[..., 0], p1[..., 1], p2[..., 0], p2[..., 1]
    x, y = px[..., None], py[..., None]  # [B, N, 1]
    ovx, ovy = p2x - p1x, p2y - p1y
    ov_sq = ovx * ovx + ovy * ovy
    # queryObstacleTreeRecursive: leftOf(p1, p2, agent), the squared distance to the line.
    agent_left = (p1x - x) * ovy - (p1y - y) * ovx
    dist_sq_line = agent_left * agent_left / ov_sq
    # insertObstacleNeighbor: the squared distance to the segment.
    r = ((x - p1x) * ovx + (y - p1y) * ovy) / ov_sq
    ex = torch.where(r < 0.0, x - p1x, torch.where(r > 1.0, x - p2x, x - (p1x + r * ovx)))
    ey = torch.where(r < 0.0, y - p1y, torch.where(r > 1.0, y - p2y, y - (p1y + r * ovy)))
    dist_sq = ex * ex + ey * ey
    rs = range_sq[..., None]
    seen = obst.valid[:, None] & active[..., None] & (agent_left < 0.0)
    seen = seen & (dist_sq_line < rs) & (dist_sq < rs)
    k_o = int(seen.sum(-1).max()) if seen.numel() else 0
    order = _tree_order(obst, agent_left >= 0.0)
    # Stable sorts: by tree order, then by distance (unseen edges last).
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

    # Per (agent, slot) the edge's table: p1, p2, directions of p1, p2 and p1's previous.
    nxt = obst.next
    table = torch.cat(
        (
            obst.point, _gather_edges(obst.point, nxt), obst.direction,
            _gather_edges(obst.direction, nxt), _gather_edges(obst.direction, obst.prev),
            obst.convex[..., None].to(dtype), _gather_edges(obst.convex, nxt)[..., None].to(dtype),
        ),
        dim=-1,
    )  # fmt: skip
    e = _gather_edges(table, idx)  # [B, N, K_o, 12]
    e = e.reshape(m, k_o, 12).permute(2, 1, 0)  # [12, K_o, M]
    p1x, p1y, p2x, p2y, d1x, d1y, d2x, d2y, dpx, dpy, c1, c2 = e.unbind(0)
    c1, c2 = c1 > 0.0, c2 > 0.0
    x, y = px.reshape(m), py.reshape(m)
    vx, vy = velocities.reshape(m, 2).unbind(-1)
    r = radii.reshape(m)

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
    leg1 = _sqrt(dist_sq1 - radius_sq)  # NaN where unused (inside the disc)
    leg2 = _sqrt(dist_sq2 - radius_sq)
    l1x, l1y = _leg(rel1x, rel1y, dist_sq1, r, leg1, 1.0)
    r1x, r1y = _leg(rel1x, rel1y, dist_sq1, r, leg1, -1.0)
    l2x, l2y = _leg(rel2x, rel2y, dist_sq2, r, leg2, 1.0)
    r2x, r2y = _leg(rel2x, rel2y, dist_sq2, r, leg2, -1.0)
    left_x = torch.where(oblique2, l2x, torch.where(oblique1 | c1, l1x, -d1x))
    left_y = torch.where(oblique2, l2y, torch.where(oblique1 | c1, l1y, -d1y))
    right_x = torch.where(oblique1, r1x, torch.where(oblique2 | c2, r2x, d1x))
    right_y = torch.where(oblique1, r1y, torch.where(oblique2 | c2, r2y, d1y))
    # The oblique cases make one vertex both ends: obstacle2 = obstacle1 or the reverse.
    same = oblique1 | oblique2
    a_x, a_y = torch.where(oblique2, p2x, p1x), torch.where(oblique2, p2y, p1y)
    b_x, b_y = torch.where(oblique1, p1x, p2x), torch.where(oblique1, p1y, p2y)
    a_convex = torch.where(oblique2, c2, c1)
    b_convex = torch.where(oblique1, c1, c2)
    a_dx, a_dy = torch.where(oblique2, d2x, d1x), torch.where(oblique2, d2y, d1y)
    b_dx, b_dy = torch.where(oblique1, d1x, d2x), torch.where(oblique1, d1y, d2y)
    # obstacle1->previous_: after obstacle1 = obstacle2 it is the original obstacle1.
    pv_x, pv_y = torch.where(oblique2, d1x, dpx), torch.where(oblique2, d1y, dpy)
    skip = (oblique1 & ~c1) | (oblique2 & ~c2)  # a non-convex vertex: ignore the obstacle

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
    t = torch.where(same, 0.5, (wlx * cvx + wly * cvy) / (cvx * cvx + cvy * cvy))
    t_left = wlx * left_x + wly * left_y
    t_right = wrx * right_x + wry * right_y
    r_inv = r * inv_th  # RVO2: radius_ * invTimeHorizonObst * v
    on_left_circle = ((t < 0.0) & (t_left < 0.0)) | (same & (t_left < 0.0) & (t_right < 0.0))
    on_right_circle = ~on_left_circle & (t > 1.0) & (t_right < 0.0)
    ulx, uly = _normalized(wlx, wly)
    urx, ury = _normalized(wrx, wry)

    inf = torch.tensor(torch.inf, dtype=dtype)
    ccx, ccy = vx - (lcx + t * cvx), vy - (lcy + t * cvy)
    dsq_cut = torch.where((t < 0.0) | (t > 1.0) | same, inf, ccx * ccx + ccy * ccy)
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

    zero = torch.zeros((), dtype=dtype)
    dx = torch.where(hit, hit_dx, torch.where(circle, uwy, dir_x))
    dy = torch.where(hit, hit_dy, torch.where(circle, -uwx, dir_y))
    qx = torch.where(hit, zero, torch.where(circle, cbx + r_inv * uwx, leg_pt_x))
    qy = torch.where(hit, zero, torch.where(circle, cby + r_inv * uwy, leg_pt_y))
    push = seen.reshape(m, k_o).t() & torch.where(hit, hit_push, ~skip & leg_push)

    # "Already covered" by an earlier pushed line: both cut-off vertices beyond it.
    r_th = inv_th * r
    a1x, a1y = inv_th * rel1x, inv_th * rel1y
    a2x, a2y = inv_th * rel2x, inv_th * rel2y
    pushed = torch.zeros_like(push)
    for k in range(k_o):
        if k:
            jdx, jdy, jqx, jqy, jok = dx[:k], dy[:k], qx[:k], qy[:k], pushed[:k]
            beyond1 = ((a1x[k] - jqx) * jdy - (a1y[k] - jqy) * jdx) - r_th >= -RVO_EPSILON
            beyond2 = ((a2x[k] - jqx) * jdy - (a2y[k] - jqy) * jdx) - r_th >= -RVO_EPSILON
            covered = (jok & beyond1 & beyond2).any(0)
            pushed[k] = push[k] & ~covered
        else:
            pushed[k] = push[k]
    lines = torch.stack((dx, dy, qx, qy), dim=1)  # [K_o, 4, M]
    lines = torch.where(pushed[:, None], lines, zero)  # no NaN from unused branches
    return lines, pushed, num_neighbors


# --------------------------------------------------------------------------------------
# linearProgram3 with hard obstacle lines
# --------------------------------------------------------------------------------------


def _project(lines: Tensor, valid: Tensor, li: Tensor):
    """Lines ``j`` ``[J, 4, R]`` projected onto line ``li`` ``[4, R]`` as in RVO2's
    ``linearProgram3``; ``(proj [J, 4, R], keep [J, R])``."""
    dix, diy, pix, piy = li.unbind(0)
    djx, djy, pjx, pjy = lines.unbind(1)
    determinant = dix * djy - diy * djx
    parallel = determinant.abs() <= RVO_EPSILON
    keep = valid & ~(parallel & ((dix * djx + diy * djy) > 0.0))
    s = (djx * (piy - pjy) - djy * (pix - pjx)) / torch.where(parallel, 1.0, determinant)
    ex, ey = djx - dix, djy - diy
    e_len_sq = ex * ex + ey * ey
    keep = keep & (e_len_sq > 0.0)
    inv_e = 1.0 / _sqrt(torch.where(keep, e_len_sq, 1.0))
    qx = torch.where(parallel, 0.5 * (pix + pjx), pix + s * dix)
    qy = torch.where(parallel, 0.5 * (piy + pjy), piy + s * diy)
    return torch.stack((ex * inv_e, ey * inv_e, qx, qy), dim=1), keep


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
    k_slots = lines.shape[0]
    res = res.clone()
    rad_sq = radius * radius
    distance = torch.zeros_like(res[0])
    if res.shape[1] == 0:
        return res
    for i in range(int(begin.min()), k_slots):
        act = valid[i] & (begin <= i) & (_violation(lines[i], res) > distance)
        rows = torch.nonzero(act).squeeze(1)
        if rows.numel() == 0:
            continue
        li = lines[i].index_select(1, rows)
        # All obstacle lines as they are, then the agent lines j < i projected onto line i.
        proj = lines[:k_obst].index_select(2, rows)
        keep = valid[:k_obst].index_select(1, rows)
        if i > k_obst:
            pj, kj = _project(
                lines[k_obst:i].index_select(2, rows), valid[k_obst:i].index_select(1, rows), li
            )
            proj, keep = torch.cat((proj, pj)), torch.cat((keep, kj))
        # linearProgram2 in direction mode along the left normal of line i.
        r_sq = rad_sq.index_select(0, rows)
        opt = torch.stack((-li[1], li[0]))
        cand = opt * radius.index_select(0, rows)
        failed = torch.zeros_like(rows, dtype=torch.bool)
        for k in range(proj.shape[0]):
            viol = (_violation(proj[k], cand) > 0.0) & keep[k] & ~failed
            sub = torch.nonzero(viol).squeeze(1)
            if sub.numel() == 0:
                continue
            ps = proj[: k + 1].index_select(2, sub)
            ok, new = _lp1(
                ps[k], ps[:k], keep[:k].index_select(1, sub), r_sq.index_select(0, sub),
                opt.index_select(1, sub), direction=True,
            )  # fmt: skip
            cand.index_copy_(1, sub, torch.where(ok, new, cand.index_select(1, sub)))
            failed.index_copy_(0, sub, ~ok)
        # A failed program keeps the previous result (RVO2: floating-point error).
        new_res = torch.where(failed, res.index_select(1, rows), cand)
        res.index_copy_(1, rows, new_res)
        distance.index_copy_(0, rows, _violation(li, new_res))
    return res


def orca_with_obstacles(
    obstacles,
    positions, velocities, pref_velocities, radii, max_speeds, active,
    time_step: float, neighbor_dist: float, max_neighbors: int, time_horizon: float,
    time_horizon_obst: float,
):  # fmt: skip
    """:func:`casn_marl.orca.orca_velocities` with obstacles, on validated inputs.

    Obstacle lines first, then the agent lines (computed as without obstacles), then
    ``linearProgram2`` over all of them and, where it fails, ``linearProgram3`` with the
    obstacle lines hard.

    Returns:
        ``(velocities [B, N, 2], num_obstacle_neighbors [B, N], needed_lp3 [B, N],
        num_agent_neighbors [B, N], num_agent_lines [B, N])``.
    """
    dtype = positions.dtype
    b, n, _ = positions.shape
    m = b * n
    k = min(max_neighbors, n - 1) if n > 0 else 0
    one = torch.tensor(1.0, dtype=dtype)
    inv_th = float(one / _in_dtype(time_horizon, dtype))
    inv_ts = float(one / _in_dtype(time_step, dtype))
    nd = torch.tensor(neighbor_dist, dtype=dtype)
    range_sq = float(nd * nd)
    o_lines, o_valid, num_obst = obstacle_lines(
        obstacles, positions, velocities, radii, max_speeds, active,
        time_horizon_obst=time_horizon_obst,
    )  # fmt: skip
    a_lines, a_valid, num_neighbors, num_lines = _agent_lines_eager(
        positions, velocities, radii, active, k, range_sq, inv_th, inv_ts
    )
    lines = torch.cat((o_lines, a_lines)).contiguous()
    valid = torch.cat((o_valid, a_valid))
    radius = max_speeds.reshape(m)
    pref = pref_velocities.reshape(m, 2).t().contiguous()
    res, line_fail = _lp2_closest(lines, valid, radius, pref, active.reshape(m))
    needed = line_fail < lines.shape[0]
    rows = torch.nonzero(needed).squeeze(1)
    if rows.numel():
        res3 = lp3_with_obstacles(
            lines.index_select(2, rows), valid.index_select(1, rows),
            line_fail.index_select(0, rows), radius.index_select(0, rows),
            res.index_select(1, rows), o_lines.shape[0],
        )  # fmt: skip
        res = res.index_copy(1, rows, res3)
    out = torch.where(active[..., None], res.t().reshape(b, n, 2), 0.0)
    return out, num_obst, needed.reshape(b, n), num_neighbors, num_lines
