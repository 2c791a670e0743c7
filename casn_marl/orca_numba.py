"""The obstacle ORCA as compiled loops per agent (numba): an opt-in accelerator.

:func:`orca_with_obstacles` returns what :func:`casn_marl.orca.orca_with_obstacles` returns
(its obstacle lines, agent lines, ``linearProgram2`` and ``linearProgram3``), and
:func:`obstacle_lines` what :func:`casn_marl.orca_obstacle_lines.obstacle_lines` returns,
bit for bit (``tests/world/test_orca_numba.py`` pins them): the same elementwise
operations on the same inputs, in float32, without fast-math (no contraction into fused
multiply-adds), with torch's ``lerp`` where the torch code blends. The torch functions
define the rules; these only run them per agent instead of per tensor. At ``B = 4096``
with 10 workers the torch version issues a few hundred tensor calls over ``[B, N, V]`` per
step, and most of their work is for edges that end up out of range, behind the agent or
already covered; an agent's own loop skips those.

Why numba and not ``torch.compile``: RVO2's neighbour loop is sequential (each edge is
tested against the lines pushed before it) with a data-dependent length, which inductor
cannot fuse, and inductor's C++ may contract or vectorise otherwise than the eager ops.

CPU and float32 only (torch's float64 square root is not correctly rounded, so no
compiled loop has its bits). Without numba installed, the world keeps torch's.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from .orca import RVO_EPSILON, _in_dtype
from .orca_obstacle_lines import _edge_table, _shared

__all__ = ["available", "obstacle_lines", "orca_with_obstacles"]

try:
    import numba
except ImportError:  # pragma: no cover - the optional dependency
    numba = None


def _array(t: Tensor, *shape: int) -> np.ndarray:
    """``t`` as a C-contiguous numpy array (of ``shape`` if given): one array layout, so
    that numba compiles each kernel once."""
    if shape:
        t = t.reshape(shape)
    return np.ascontiguousarray(t.detach().numpy())


def available() -> bool:
    """Whether numba is installed (the kernels can run)."""
    return numba is not None


# --------------------------------------------------------------------------------------
# one agent's obstacle lines (casn_marl.orca_obstacle_lines)
# --------------------------------------------------------------------------------------


def _obstacle_row(table, valid, path_node, path_side, env, x, y, vx, vy, r, speed, c, s, out):
    """RVO2's ``computeObstacleNeighbors`` and the obstacle loop of ``computeNewVelocity``
    for one agent of env ``env`` (row ``env`` of the per-env tables, 0 for a shared set):
    its pushed lines into ``out [V, 4]`` in order. ``c`` = ``(time_horizon_obst,
    1 / time_horizon_obst, -RVO_EPSILON, 1, inf)``; ``s`` = scratch ``(agent_left, near
    [V] float, order [V] int64)``. Returns ``(neighbours, pushed)``.
    """
    th, inv_th, neg_eps, one, inf = c[0], c[1], c[2], c[3], c[4]
    zero, half = one - one, one / (one + one)
    agent_left, near, order = s
    v_count = valid.shape[1]
    base = env * v_count
    rng = th * speed + r
    range_sq = rng * rng
    # computeObstacleNeighbors: every edge's side, line and segment distance.
    k = 0
    for e in range(v_count):
        i = base + e
        p1x, p1y, p2x, p2y = table[i, 0], table[i, 1], table[i, 2], table[i, 3]
        ovx, ovy = p2x - p1x, p2y - p1y
        dx1, dy1 = x - p1x, y - p1y
        left = dy1 * ovx - dx1 * ovy
        agent_left[e] = left
        if not (valid[env, e] and left < 0.0):  # an edge seen from behind
            continue
        ov_sq = ovx * ovx + ovy * ovy
        if not left * left / ov_sq < range_sq:
            continue
        t = (dx1 * ovx + dy1 * ovy) / ov_sq
        if t < 0.0:
            ex, ey = dx1, dy1
        elif t > 1.0:
            ex, ey = x - p2x, y - p2y
        else:
            ex, ey = x - (p1x + t * ovx), y - (p1y + t * ovy)
        dist_sq = ex * ex + ey * ey
        if dist_sq < range_sq:
            near[k] = dist_sq
            order[k] = e
            k += 1
    if k == 0:
        return 0, 0
    # By distance, ties (the two edges of a corner seen from beyond it) in the kd-tree's
    # visiting order: an insertion sort.
    for j in range(1, k):
        e, d_e = order[j], near[j]
        i = j - 1
        while i >= 0:
            if near[i] < d_e:
                break
            if near[i] == d_e and _tree_before(path_node, path_side, env, order[i], e, agent_left):
                break
            order[i + 1], near[i + 1] = order[i], near[i]
            i -= 1
        order[i + 1], near[i + 1] = e, d_e
    # computeNewVelocity's obstacle loop: skip edges the pushed lines already cover.
    r_th = inv_th * r
    pushed = 0
    for j in range(k):
        i = base + order[j]
        e1x, e1y = inv_th * (table[i, 0] - x), inv_th * (table[i, 1] - y)
        e2x, e2y = inv_th * (table[i, 2] - x), inv_th * (table[i, 3] - y)
        covered = False
        for q in range(pushed):
            ldx, ldy, lqx, lqy = out[q, 0], out[q, 1], out[q, 2], out[q, 3]
            if (((e1x - lqx) * ldy - (e1y - lqy) * ldx) - r_th >= neg_eps) and (
                ((e2x - lqx) * ldy - (e2y - lqy) * ldx) - r_th >= neg_eps
            ):
                covered = True
                break
        if covered:
            continue
        ok, dx, dy, qx, qy = _edge_line(
            table, i, x, y, vx, vy, r, r_th, inv_th, one, zero, half, inf
        )
        if ok:
            out[pushed, 0], out[pushed, 1], out[pushed, 2], out[pushed, 3] = dx, dy, qx, qy
            pushed += 1
    return k, pushed


def _tree_digit(side, left):
    """An edge's digit at one depth of RVO2's kd-tree visiting order (as
    :func:`casn_marl.orca_obstacle_lines._tree_order`): the node itself 1, the subtree on
    the agent's side of the node (``left``: its ``agent_left``) 0, the other one 2;
    0 past the edge's own node (side -1)."""
    if side == 1:
        return 1
    if side == 0:
        return 0 if left >= 0.0 else 2
    if side == 2:
        return 2 if left >= 0.0 else 0
    return 0


def _tree_before(path_node, path_side, env, e1, e2, agent_left):
    """Whether the kd-tree visits edge ``e1`` before edge ``e2`` for an agent with
    ``agent_left`` (``e1 != e2``): ``_tree_order``'s keys are base-3 numbers of one digit
    per depth, so the first depth where the two paths part decides. Down to it both
    paths pass the same nodes, on the same sides."""
    for d in range(path_node.shape[2]):
        s1, s2 = path_side[env, e1, d], path_side[env, e2, d]
        if s1 != s2:
            left = agent_left[path_node[env, e1, d]]
            return _tree_digit(s1, left) < _tree_digit(s2, left)
    return e1 < e2  # not reached for distinct edges


def _normalized(x, y, one):
    """RVO2's ``normalize``: ``v * (1 / abs(v))``."""
    inv = one / np.sqrt(x * x + y * y)
    return x * inv, y * inv


def _leg(rx, ry, dist_sq, r, leg, one, left):
    """A leg direction from a vertex at ``(rx, ry)``, as
    :func:`casn_marl.orca_obstacle_lines._leg`: left (``left``) or right rotation."""
    inv = one / dist_sq
    if left:
        return (rx * leg - ry * r) * inv, (rx * r + ry * leg) * inv
    return (rx * leg + ry * r) * inv, (-rx * r + ry * leg) * inv


def _edge_line(table, i, x, y, vx, vy, r, r_inv, inv_th, one, zero, half, inf):
    """:func:`casn_marl.orca_obstacle_lines._edge_line` for one agent and the edge of
    ``table`` row ``i``: ``(push, dx, dy, qx, qy)``."""
    p1x, p1y, p2x, p2y = table[i, 0], table[i, 1], table[i, 2], table[i, 3]
    d1x, d1y, d2x, d2y = table[i, 4], table[i, 5], table[i, 6], table[i, 7]
    dpx, dpy = table[i, 8], table[i, 9]
    c1, c2 = table[i, 10] > 0.0, table[i, 11] > 0.0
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
    if s < 0.0 and dist_sq1 <= radius_sq:
        nx, ny = _normalized(-rel1y, rel1x, one)
        return c1, nx, ny, zero, zero
    if s > 1.0 and dist_sq2 <= radius_sq:
        nx, ny = _normalized(-rel2y, rel2x, one)
        return c2 and (rel2x * d2y - rel2y * d2x >= 0.0), nx, ny, zero, zero
    if s >= 0.0 and s <= 1.0 and dist_sq_line <= radius_sq:
        return True, -d1x, -d1y, zero, zero

    # No collision: legs. Viewed obliquely, both legs come from one vertex.
    o1 = s < 0.0 and dist_sq_line <= radius_sq
    o2 = not o1 and s > 1.0 and dist_sq_line <= radius_sq
    same = o1 or o2
    leg1 = np.sqrt(dist_sq1 - radius_sq)
    leg2 = np.sqrt(dist_sq2 - radius_sq)
    l1x, l1y = _leg(rel1x, rel1y, dist_sq1, r, leg1, one, True)
    r2x, r2y = _leg(rel2x, rel2y, dist_sq2, r, leg2, one, False)
    if o2:
        left_x, left_y = _leg(rel2x, rel2y, dist_sq2, r, leg2, one, True)
    elif o1 or c1:
        left_x, left_y = l1x, l1y
    else:
        left_x, left_y = -d1x, -d1y
    if o1:
        right_x, right_y = _leg(rel1x, rel1y, dist_sq1, r, leg1, one, False)
    elif o2 or c2:
        right_x, right_y = r2x, r2y
    else:
        right_x, right_y = d1x, d1y
    a_x, a_y = (p2x, p2y) if o2 else (p1x, p1y)
    b_x, b_y = (p1x, p1y) if o1 else (p2x, p2y)
    a_convex = c2 if o2 else c1
    b_convex = c1 if o1 else c2
    a_dx, a_dy = (d2x, d2y) if o2 else (d1x, d1y)
    b_dx, b_dy = (d1x, d1y) if o1 else (d2x, d2y)
    pv_x, pv_y = (d1x, d1y) if o2 else (dpx, dpy)
    skip = (o1 and not c1) or (o2 and not c2)

    # Legs never point into a neighbouring edge at a convex vertex: take its cut-off line.
    left_foreign = a_convex and (left_x * (-pv_y) - left_y * (-pv_x) >= 0.0)
    if left_foreign:
        left_x, left_y = -pv_x, -pv_y
    right_foreign = b_convex and (right_x * b_dy - right_y * b_dx <= 0.0)
    if right_foreign:
        right_x, right_y = b_dx, b_dy

    lcx, lcy = inv_th * (a_x - x), inv_th * (a_y - y)  # cut-off centres
    rcx, rcy = inv_th * (b_x - x), inv_th * (b_y - y)
    cvx, cvy = rcx - lcx, rcy - lcy
    wlx, wly = vx - lcx, vy - lcy
    wrx, wry = vx - rcx, vy - rcy
    t_cut = half if same else (wlx * cvx + wly * cvy) / (cvx * cvx + cvy * cvy)
    t_left = wlx * left_x + wly * left_y
    t_right = wrx * right_x + wry * right_y
    on_left_circle = (t_cut < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0)
    on_right_circle = not on_left_circle and t_cut > 1.0 and t_right < 0.0
    if on_left_circle or on_right_circle:
        if on_left_circle:
            ux, uy = _normalized(wlx, wly, one)
            cbx, cby = lcx, lcy
        else:
            ux, uy = _normalized(wrx, wry, one)
            cbx, cby = rcx, rcy
        return not skip, uy, -ux, cbx + r_inv * ux, cby + r_inv * uy

    if t_cut < 0.0 or t_cut > 1.0 or same:
        dsq_cut = inf
    else:
        ccx, ccy = vx - (lcx + t_cut * cvx), vy - (lcy + t_cut * cvy)
        dsq_cut = ccx * ccx + ccy * ccy
    if t_left < 0.0:
        dsq_left = inf
    else:
        clx, cly = vx - (lcx + t_left * left_x), vy - (lcy + t_left * left_y)
        dsq_left = clx * clx + cly * cly
    if t_right < 0.0:
        dsq_right = inf
    else:
        crx, cry = vx - (rcx + t_right * right_x), vy - (rcy + t_right * right_y)
        dsq_right = crx * crx + cry * cry
    if dsq_cut <= dsq_left and dsq_cut <= dsq_right:
        dir_x, dir_y, bx, by, push = -a_dx, -a_dy, lcx, lcy, True
    elif dsq_left <= dsq_right:
        dir_x, dir_y, bx, by, push = left_x, left_y, lcx, lcy, not left_foreign
    else:
        dir_x, dir_y, bx, by, push = -right_x, -right_y, rcx, rcy, not right_foreign
    return push and not skip, dir_x, dir_y, bx + r_inv * (-dir_y), by + r_inv * dir_x


# --------------------------------------------------------------------------------------
# one agent's agent lines (casn_marl.orca._neighbors and _orca_line)
# --------------------------------------------------------------------------------------


def _lerp(start, end, weight, one):
    """torch's vectorised CPU ``lerp`` (``coeff * (end - start) + base``; a fused
    multiply-add there, exact here too for the 0/1 weights the torch code blends with)."""
    if weight < 0.5:
        return weight * (end - start) + start
    return (weight - one) * (end - start) + end


def _agent_line(rx, ry, dist_sq, rvx, rvy, vx, vy, r_comb, inv_th, inv_ts, one, zero, half):
    """:func:`casn_marl.orca._orca_line` for one neighbour: ``(defined, dx, dy, qx, qy)``."""
    r_comb_sq = r_comb * r_comb
    collision = one if dist_sq <= r_comb_sq else zero
    inv = inv_ts if collision > zero else inv_th
    wx = rvx - inv * rx
    wy = rvy - inv * ry
    w_len_sq = wx * wx + wy * wy
    dot = wx * rx + wy * ry
    circle = one if (-dot > 0.0 and dot * dot > r_comb_sq * w_len_sq) else zero
    circle = max(collision, circle)
    root = np.sqrt(_lerp(dist_sq - r_comb_sq, w_len_sq, circle, one))
    inv_w = one / (one if root == 0.0 else root)
    ux = wx * inv_w
    uy = wy * inv_w
    s = r_comb * inv - root
    c_ux = s * ux
    c_uy = s * uy
    inv_d = one / (one if dist_sq == 0.0 else dist_sq)
    leg_s = root if rx * wy - ry * wx > 0.0 else -root
    l_dx = (rx * leg_s - ry * r_comb) * inv_d
    l_dy = (rx * r_comb + ry * leg_s) * inv_d
    rv_dot = rvx * l_dx + rvy * l_dy
    l_ux = rv_dot * l_dx - rvx
    l_uy = rv_dot * l_dy - rvy
    defined = collision == zero or w_len_sq > 0.0
    dx = _lerp(l_dx, uy, circle, one)
    dy = _lerp(l_dy, -ux, circle, one)
    qx = vx + half * _lerp(l_ux, c_ux, circle, one)
    qy = vy + half * _lerp(l_uy, c_uy, circle, one)
    return defined, dx, dy, qx, qy


def _agent_row(pos, vel, radius, active, first, n, row, k_max, c, nbr, cand, out, valid, start):
    """RVO2's ``computeAgentNeighbors`` (the ``k_max`` nearest active others closer than
    ``sqrt(range_sq)``, ties by index) and their ORCA lines for agent ``row`` of the env
    whose agents are rows ``first .. first + n``: into ``out [start:, 4]`` and ``valid``.
    ``c`` = ``(range_sq, 1 / time_horizon, 1 / time_step, 1, 0.5)``; ``nbr [k_max]`` and
    ``cand`` = ``(index [N], distance [N])`` scratch. Returns ``(neighbours, lines)``."""
    if k_max == 0:
        return 0, 0
    range_sq, inv_th, inv_ts, one, half = c[0], c[1], c[2], c[3], c[4]
    zero = one - one
    x, y = pos[row, 0], pos[row, 1]
    # The candidates in index order, then each one's rank by (distance, index): the
    # first k_max of a stable sort, without an insertion's unpredictable branches.
    cand_i, cand_d = cand
    m = 0
    for j in range(first, first + n):
        dx, dy = pos[j, 0] - x, pos[j, 1] - y
        dsq = dx * dx + dy * dy
        if j != row and active[j] and dsq < range_sq:
            cand_i[m], cand_d[m] = j, dsq
            m += 1
    for a in range(m):
        d_a, rank = cand_d[a], 0
        for b in range(m):
            rank += (cand_d[b] < d_a) | ((cand_d[b] == d_a) & (b < a))
        if rank < k_max:
            nbr[rank] = cand_i[a]
    k = min(m, k_max)
    vx, vy, r = vel[row, 0], vel[row, 1], radius[row]
    lines = 0
    for q in range(k):
        j = nbr[q]
        rx, ry = pos[j, 0] - x, pos[j, 1] - y
        ok, dx, dy, qx, qy = _agent_line(
            rx, ry, rx * rx + ry * ry, vx - vel[j, 0], vy - vel[j, 1], vx, vy,
            r + radius[j], inv_th, inv_ts, one, zero, half,
        )  # fmt: skip
        out[start + q, 0], out[start + q, 1], out[start + q, 2], out[start + q, 3] = dx, dy, qx, qy
        valid[start + q] = ok
        lines += ok
    return k, lines


# --------------------------------------------------------------------------------------
# one agent's linear programs (casn_marl.orca._lp2_closest and _lp3)
# --------------------------------------------------------------------------------------


def _violation(lines, k, x, y):
    """RVO2's ``det(line.direction, line.point - result)`` of line ``k``: > 0 violated."""
    return lines[k, 0] * (lines[k, 3] - y) - lines[k, 1] * (lines[k, 2] - x)


def _lp1(lines, valid, k, radius_sq, opt_x, opt_y, direction, eps):
    """``linearProgram1`` on line ``k`` of ``lines [K, 4]`` against the valid lines before
    it, as :func:`casn_marl.orca._lp1`: ``(ok, x, y)``."""
    dkx, dky, pkx, pky = lines[k, 0], lines[k, 1], lines[k, 2], lines[k, 3]
    dot = pkx * dkx + pky * dky
    disc = (dot * dot + radius_sq) - (pkx * pkx + pky * pky)
    if not disc >= 0.0:
        return False, opt_x, opt_y
    sq = np.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for j in range(k):
        if not valid[j]:
            continue
        djx, djy, pjx, pjy = lines[j, 0], lines[j, 1], lines[j, 2], lines[j, 3]
        denom = dkx * djy - dky * djx
        numer = djx * (pky - pjy) - djy * (pkx - pjx)
        if abs(denom) <= eps:
            if numer < 0.0:
                return False, opt_x, opt_y
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
    if not t_left <= t_right:
        return False, opt_x, opt_y
    if direction:
        t = t_right if opt_x * dkx + opt_y * dky > 0.0 else t_left
    else:
        t = dkx * (opt_x - pkx) + dky * (opt_y - pky)
        t = min(max(t, t_left), t_right)
    return True, pkx + t * dkx, pky + t * dky


def _solve_row(lines, valid, count, k_obst, r, px, py, c, proj, keep):
    """``linearProgram2`` (closest point) over ``lines [:count]`` and, where it fails,
    ``linearProgram3`` with the first ``k_obst`` lines hard, for one agent of max speed
    ``r`` and preferred velocity ``(px, py)``. ``c`` = ``(RVO_EPSILON, 1, 0.5)``;
    ``proj``, ``keep`` scratch. Returns ``(x, y, lp3_needed)``."""
    eps, one, half = c[0], c[1], c[2]
    radius_sq = r * r
    pref_sq = px * px + py * py
    if pref_sq > radius_sq:
        inv = one / np.sqrt(pref_sq)
        x, y = (px * inv) * r, (py * inv) * r
    else:
        x, y = px, py
    begin = count
    for k in range(count):
        if valid[k] and _violation(lines, k, x, y) > 0.0:
            ok, nx, ny = _lp1(lines, valid, k, radius_sq, px, py, False, eps)
            if not ok:
                begin = k
                break
            x, y = nx, ny
    if begin == count:
        return x, y, False
    distance = x - x
    for i in range(begin, count):
        if not (valid[i] and _violation(lines, i, x, y) > distance):
            continue
        dix, diy, pix, piy = lines[i, 0], lines[i, 1], lines[i, 2], lines[i, 3]
        for j in range(count):  # projLines: the obstacle lines as they are, then ...
            keep[j] = False
            if j < k_obst:
                if valid[j]:
                    proj[j, 0], proj[j, 1] = lines[j, 0], lines[j, 1]
                    proj[j, 2], proj[j, 3] = lines[j, 2], lines[j, 3]
                    keep[j] = True
                continue
            if j >= i or not valid[j]:
                continue
            # ... the agent lines j < i projected onto line i.
            djx, djy, pjx, pjy = lines[j, 0], lines[j, 1], lines[j, 2], lines[j, 3]
            determinant = dix * djy - diy * djx
            parallel = abs(determinant) <= eps
            if parallel and (dix * djx + diy * djy) > 0.0:
                continue  # the same direction: adds nothing
            ex, ey = djx - dix, djy - diy
            e_len_sq = ex * ex + ey * ey
            if not e_len_sq > 0.0:
                continue
            inv_e = one / np.sqrt(e_len_sq)
            proj[j, 0], proj[j, 1] = ex * inv_e, ey * inv_e
            if parallel:
                proj[j, 2], proj[j, 3] = half * (pix + pjx), half * (piy + pjy)
            else:
                s = (djx * (piy - pjy) - djy * (pix - pjx)) / determinant
                proj[j, 2], proj[j, 3] = pix + s * dix, piy + s * diy
            keep[j] = True
        # linearProgram2 in direction mode along line i's left normal.
        ox, oy = -diy, dix
        cx, cy = ox * r, oy * r
        ok = True
        for k in range(count):
            if keep[k] and _violation(proj, k, cx, cy) > 0.0:
                ok, nx, ny = _lp1(proj, keep, k, radius_sq, ox, oy, True, eps)
                if not ok:
                    break
                cx, cy = nx, ny
        if ok:  # else the previous result (RVO2: "should in principle not happen")
            x, y = cx, cy
        distance = _violation(lines, i, x, y)
    return x, y, True


# --------------------------------------------------------------------------------------
# the kernels
# --------------------------------------------------------------------------------------


def _obstacle_kernel(
    table, valid, path_node, path_side, per_env, n, pos, vel, radius, speed, active, c
):
    """:func:`obstacle_lines` on arrays: ``(lines [P, 4, M], counts [M], neighbours [M])``."""
    m, v_count = pos.shape[0], valid.shape[1]
    scratch = _scratch(v_count, pos.dtype)
    lines = np.empty((m, v_count, 4), dtype=pos.dtype)
    counts = np.zeros(m, dtype=np.int64)
    num = np.zeros(m, dtype=np.int64)
    for row in range(m):
        if active[row]:
            env = row // n if per_env > 1 else 0
            num[row], counts[row] = _obstacle_row(
                table, valid, path_node, path_side, env, pos[row, 0], pos[row, 1],
                vel[row, 0], vel[row, 1], radius[row], speed[row], c, scratch, lines[row],
            )  # fmt: skip
    p = counts.max() if m else 0
    out = np.zeros((p, 4, m), dtype=pos.dtype)  # slot-major, as the torch version's
    for row in range(m):
        for q in range(counts[row]):
            for j in range(4):
                out[q, j, row] = lines[row, q, j]
    return out, counts, num


def _scratch(v_count, dtype):
    """:func:`_obstacle_row`'s scratch: ``(agent_left, near, order)``."""
    agent_left, near = np.empty(v_count, dtype=dtype), np.empty(v_count, dtype=dtype)
    return agent_left, near, np.empty(v_count, dtype=np.int64)


def _orca_kernel(
    table, valid, path_node, path_side, per_env, n, solve, k_max, info,
    pos, vel, pref, radius, speed, active, c_obst, c_agent, c_lp,
):  # fmt: skip
    """:func:`orca_with_obstacles` on arrays, row by row: ``(velocity [M, 2], obstacle
    neighbours, lp3 needed, agent neighbours, agent lines [M])``; without ``info`` the
    seen-only rows are skipped (their counts stay 0)."""
    m, v_count = pos.shape[0], valid.shape[1]
    scratch = _scratch(v_count, pos.dtype)
    size = v_count + max(k_max, 1)
    lines = np.empty((size, 4), dtype=pos.dtype)
    ok = np.zeros(size, dtype=np.bool_)
    proj = np.empty((size, 4), dtype=pos.dtype)
    keep = np.empty(size, dtype=np.bool_)
    nbr = np.empty(max(k_max, 1), dtype=np.int64)
    cand = (np.empty(n, dtype=np.int64), np.empty(n, dtype=pos.dtype))
    out = np.zeros((m, 2), dtype=pos.dtype)
    num_obst = np.zeros(m, dtype=np.int64)
    needed = np.zeros(m, dtype=np.bool_)
    num_agents = np.zeros(m, dtype=np.int64)
    num_lines = np.zeros(m, dtype=np.int64)
    for row in range(m):
        if not active[row]:
            continue
        env, i = row // n, row % n
        wanted = i < solve
        if not (wanted or info):
            continue
        pushed = 0
        if wanted:
            num_obst[row], pushed = _obstacle_row(
                table, valid, path_node, path_side, env if per_env > 1 else 0,
                pos[row, 0], pos[row, 1], vel[row, 0], vel[row, 1], radius[row], speed[row],
                c_obst, scratch, lines,
            )  # fmt: skip
            for q in range(pushed):
                ok[q] = True
        num_agents[row], num_lines[row] = _agent_row(
            pos, vel, radius, active, env * n, n, row, k_max, c_agent, nbr, cand, lines, ok,
            pushed,
        )  # fmt: skip
        if wanted:
            out[row, 0], out[row, 1], needed[row] = _solve_row(
                lines, ok, pushed + num_agents[row], pushed, speed[row],
                pref[row, 0], pref[row, 1], c_lp, proj, keep,
            )  # fmt: skip
    return out, num_obst, needed, num_agents, num_lines


if numba is not None:
    _jit = numba.njit(cache=True, error_model="numpy")
    _tree_digit, _tree_before = _jit(_tree_digit), _jit(_tree_before)
    _normalized, _leg, _edge_line = map(_jit, (_normalized, _leg, _edge_line))
    _obstacle_row, _lerp, _agent_line, _agent_row = map(
        _jit, (_obstacle_row, _lerp, _agent_line, _agent_row)
    )
    _violation, _lp1, _solve_row, _scratch = map(_jit, (_violation, _lp1, _solve_row, _scratch))
    _obstacle_kernel, _orca_kernel = map(_jit, (_obstacle_kernel, _orca_kernel))


def _obstacle_arrays(obst) -> tuple:
    """The kernels' view of an ObstacleSet: ``(table, valid, path_node, path_side,
    per_env)``, a shared set's tables once."""
    shared = _shared(obst)
    table = _edge_table(obst)[0]
    arrays = map(_array, (table, shared.valid, shared.path_node, shared.path_side))
    return (*arrays, shared.batch_size)


def _obstacle_constants(time_horizon_obst: float, dtype) -> np.ndarray:
    """:func:`_obstacle_row`'s ``c``: ``(time_horizon_obst, 1 / time_horizon_obst,
    -RVO_EPSILON, 1, inf)`` in ``dtype``, rounded as the torch version rounds them."""
    th = torch.tensor(time_horizon_obst, dtype=dtype)
    one = torch.tensor(1.0, dtype=dtype)
    c = torch.stack((th, one / th, torch.tensor(-RVO_EPSILON), one, torch.tensor(torch.inf)))
    return _array(c.to(dtype))


def _check(positions: Tensor) -> None:
    if numba is None:
        raise RuntimeError("the obstacle ORCA kernel needs numba: pip install numba")
    if positions.device.type != "cpu" or positions.dtype != torch.float32:
        raise ValueError(
            f"positions: the numba kernel runs in float32 on the CPU, got "
            f"{positions.dtype} on {positions.device}"
        )


def obstacle_lines(
    obst,
    positions: Tensor,
    velocities: Tensor,
    radii: Tensor,
    max_speeds: Tensor,
    active: Tensor,
    *,
    time_horizon_obst: float,
):
    """:func:`casn_marl.orca_obstacle_lines.obstacle_lines` (same arguments, same
    returns, same bits), one compiled loop per agent."""
    _check(positions)
    b, n, _ = positions.shape
    m = b * n
    dtype = positions.dtype
    obst = obst.expand(b)
    if m == 0:
        none = torch.zeros((0, m), dtype=torch.bool)
        return positions.new_zeros((0, 4, m)), none, active.new_zeros((b, n), dtype=torch.long)
    lines, counts, num = _obstacle_kernel(
        *_obstacle_arrays(obst), n,
        _array(positions, m, 2), _array(velocities, m, 2), _array(radii, m),
        _array(max_speeds, m), _array(active, m), _obstacle_constants(time_horizon_obst, dtype),
    )  # fmt: skip
    pushed = torch.arange(lines.shape[0])[:, None] < torch.from_numpy(counts)[None]
    return torch.from_numpy(lines), pushed, torch.from_numpy(num).reshape(b, n)


def orca_with_obstacles(
    obstacles, positions, velocities, pref_velocities, radii, max_speeds, active,
    time_step: float, neighbor_dist: float, max_neighbors: int, time_horizon: float,
    time_horizon_obst: float, solve: int | None = None, info: bool = True,
):  # fmt: skip
    """:func:`casn_marl.orca.orca_with_obstacles` (same arguments on validated inputs, same
    returns, same bits), one compiled loop per agent. ``info=False``: only the velocities
    are wanted (the seen-only agents' neighbour counts are then left 0)."""
    _check(positions)
    b, n, _ = positions.shape
    m = b * n
    dtype = positions.dtype
    if m == 0:  # no agent: no line
        none = [torch.zeros((b, n), dtype=torch.long) for _ in range(3)]
        needed = torch.zeros((b, n), dtype=torch.bool)
        return positions.new_zeros((b, n, 2)), none[0], needed, none[1], none[2]
    k = min(max_neighbors, n - 1) if n > 0 else 0
    one = torch.tensor(1.0, dtype=dtype)
    nd = torch.tensor(neighbor_dist, dtype=dtype)
    c_agent = torch.stack(
        (nd * nd, one / _in_dtype(time_horizon, dtype), one / _in_dtype(time_step, dtype),
         one, torch.tensor(0.5)),
    )  # fmt: skip
    c_lp = torch.tensor([RVO_EPSILON, 1.0, 0.5], dtype=dtype)
    out, num_obst, needed, num_agents, num_lines = _orca_kernel(
        *_obstacle_arrays(obstacles.expand(b)), n, n if solve is None else min(solve, n), k, info,
        _array(positions, m, 2), _array(velocities, m, 2), _array(pref_velocities, m, 2),
        _array(radii, m), _array(max_speeds, m), _array(active, m),
        _obstacle_constants(time_horizon_obst, dtype), _array(c_agent.to(dtype)), _array(c_lp),
    )  # fmt: skip
    shape = (b, n)
    return (
        torch.from_numpy(out).reshape(b, n, 2),
        torch.from_numpy(num_obst).reshape(shape),
        torch.from_numpy(needed).reshape(shape),
        torch.from_numpy(num_agents).reshape(shape),
        torch.from_numpy(num_lines).reshape(shape),
    )
