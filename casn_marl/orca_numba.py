"""The obstacle ORCA as compiled loops per agent (numba): an opt-in accelerator.

:func:`obstacle_lines` returns what :func:`casn_marl.orca_obstacle_lines.obstacle_lines`
returns, and :func:`solve` what :func:`casn_marl.orca._lp2_closest` and
:func:`casn_marl.orca._lp3` return, bit for bit (``tests/world/test_orca_numba.py`` pins
them): the same elementwise operations on the same inputs, in float32, without fast-math
(no contraction into fused multiply-adds). The torch functions define the rules; these
only run them per agent instead of per tensor. At ``B = 4096`` with 10 workers the
torch version issues a few hundred tensor calls over ``[B, N, V]`` per step, and most of
their work is for edges that end up out of range, behind the agent or already covered;
an agent's own loop skips those.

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

from .orca import RVO_EPSILON
from .orca_obstacle_lines import _edge_table, _shared

__all__ = ["available", "obstacle_lines", "solve"]

try:
    import numba
except ImportError:  # pragma: no cover - the optional dependency
    numba = None


def _array(t: Tensor, *shape: int) -> np.ndarray:
    """``t`` as a C-contiguous numpy array (of ``shape`` if given): one array layout, so
    that numba compiles each kernel once per dtype."""
    if shape:
        t = t.reshape(shape)
    return np.ascontiguousarray(t.detach().numpy())


def available() -> bool:
    """Whether numba is installed (the kernel can run)."""
    return numba is not None


def _kernel(
    table, valid, path_node, path_side, per_env, n, pos, vel, radius, max_speed, active, const
):  # fmt: skip
    """Per agent row: neighbours, then RVO2's loop over them (see the module docstring).

    ``const`` = ``(time_horizon_obst, 1 / time_horizon_obst, -RVO_EPSILON, 1, inf)`` in the
    working dtype. Returns ``(lines [P, 4, M], counts [M], num_neighbors [M])``, ``P`` the
    most lines of a row.
    """
    m = pos.shape[0]
    v_count = valid.shape[1]
    depth = path_node.shape[2]
    th, inv_th, neg_eps, one, inf = const[0], const[1], const[2], const[3], const[4]
    zero = one - one
    half = one / (one + one)
    lines = np.empty((m, v_count, 4), dtype=pos.dtype)  # row-major scratch
    counts = np.zeros(m, dtype=np.int64)
    num_neighbors = np.zeros(m, dtype=np.int64)
    agent_left = np.empty(v_count, dtype=pos.dtype)
    near = np.empty(v_count, dtype=pos.dtype)  # the distances of order's edges
    key = np.empty(v_count, dtype=np.int64)
    order = np.empty(v_count, dtype=np.int64)
    place = np.empty(depth, dtype=np.int64)
    for d in range(depth):
        place[d] = 3 ** (depth - 1 - d)
    for row in range(m):
        if not active[row]:
            continue
        env = row // n if per_env > 1 else 0
        base = env * v_count
        x, y = pos[row, 0], pos[row, 1]
        vx, vy = vel[row, 0], vel[row, 1]
        r = radius[row]
        rng = th * max_speed[row] + r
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
            s = (dx1 * ovx + dy1 * ovy) / ov_sq
            if s < 0.0:
                ex, ey = dx1, dy1
            elif s > 1.0:
                ex, ey = x - p2x, y - p2y
            else:
                ex, ey = x - (p1x + s * ovx), y - (p1y + s * ovy)
            dist_sq = ex * ex + ey * ey
            if dist_sq < range_sq:
                near[k] = dist_sq
                order[k] = e
                k += 1
        num_neighbors[row] = k
        if k == 0:
            continue
        # By distance, ties (rare: the two edges of a corner) by the kd-tree's visiting
        # order: an insertion sort on (distance, key), the keys made only for ties.
        for j in range(k):
            key[j] = -1
        for j in range(1, k):
            e, d_e, key_e = order[j], near[j], -1
            i = j - 1
            while i >= 0:
                if near[i] < d_e:
                    break
                if near[i] == d_e:
                    if key[i] < 0:
                        key[i] = _tree_key(path_node, path_side, env, order[i], agent_left, place)
                    if key_e < 0:
                        key_e = _tree_key(path_node, path_side, env, e, agent_left, place)
                    if key[i] < key_e:
                        break
                order[i + 1], near[i + 1], key[i + 1] = order[i], near[i], key[i]
                i -= 1
            order[i + 1], near[i + 1], key[i + 1] = e, d_e, key_e
        # computeNewVelocity's obstacle loop: skip edges the pushed lines already cover.
        r_th = inv_th * r
        pushed = 0
        for j in range(k):
            i = base + order[j]
            e1x, e1y = inv_th * (table[i, 0] - x), inv_th * (table[i, 1] - y)
            e2x, e2y = inv_th * (table[i, 2] - x), inv_th * (table[i, 3] - y)
            covered = False
            for q in range(pushed):
                ldx, ldy, lqx, lqy = (
                    lines[row, q, 0],
                    lines[row, q, 1],
                    lines[row, q, 2],
                    lines[row, q, 3],
                )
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
                lines[row, pushed, 0] = dx
                lines[row, pushed, 1] = dy
                lines[row, pushed, 2] = qx
                lines[row, pushed, 3] = qy
                pushed += 1
        counts[row] = pushed
    p = counts.max() if m else 0
    out = np.zeros((p, 4, m), dtype=pos.dtype)  # slot-major, as the torch version's
    for row in range(m):
        for q in range(counts[row]):
            for c in range(4):
                out[q, c, row] = lines[row, q, c]
    return out, counts, num_neighbors


def _tree_key(path_node, path_side, env, e, agent_left, place):
    """Edge ``e``'s key in RVO2's kd-tree visiting order for an agent with ``agent_left``
    (as :func:`casn_marl.orca_obstacle_lines._tree_order`): per depth a base-3 digit, the
    node itself 1, its subtree on the agent's side first (0), the other one 2."""
    total = 0
    for d in range(path_node.shape[2]):
        side = path_side[env, e, d]
        if side == 1:
            total += place[d]
        elif side == 0:
            if not agent_left[path_node[env, e, d]] >= 0.0:
                total += 2 * place[d]
        elif side == 2:
            if agent_left[path_node[env, e, d]] >= 0.0:
                total += 2 * place[d]
    return total


def _normalized(x, y, one):
    inv = one / np.sqrt(x * x + y * y)
    return x * inv, y * inv


def _leg(rx, ry, dist_sq, r, leg, one, left):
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


def _lp1(lines, valid, row, k, radius_sq, opt_x, opt_y, direction, eps):
    """``linearProgram1`` on slot ``k`` of ``lines [K, 4, M]`` column ``row`` against the
    valid slots before it, as :func:`casn_marl.orca._lp1`: ``(ok, x, y)``."""
    dkx, dky, pkx, pky = lines[k, 0, row], lines[k, 1, row], lines[k, 2, row], lines[k, 3, row]
    dot = pkx * dkx + pky * dky
    disc = (dot * dot + radius_sq) - (pkx * pkx + pky * pky)
    if not disc >= 0.0:
        return False, opt_x, opt_y
    sq = np.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for j in range(k):
        if not valid[j, row]:
            continue
        djx, djy, pjx, pjy = lines[j, 0, row], lines[j, 1, row], lines[j, 2, row], lines[j, 3, row]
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


def _violation(lines, k, row, x, y):
    """RVO2's ``det(line.direction, line.point - result)`` of slot ``k``: > 0 violated."""
    return lines[k, 0, row] * (lines[k, 3, row] - y) - lines[k, 1, row] * (lines[k, 2, row] - x)


def _solve(lines, valid, radius, pref, alive, k_obst, const):
    """``linearProgram2`` (closest point) for every row and ``linearProgram3`` where it
    fails, as :func:`casn_marl.orca._lp2_closest` and :func:`casn_marl.orca._lp3`.

    ``lines [K, 4, M]`` (obstacle slots first), ``valid [K, M]``, ``radius [M]``, ``pref
    [2, M]``, ``alive [M]``; ``const`` = ``(RVO_EPSILON, 1, 0.5)``. Returns ``(res
    [2, M], line_fail [M])`` (``K`` where the 2-D program succeeded).
    """
    k_slots, _, m = lines.shape
    eps, one, half = const[0], const[1], const[2]
    res = np.empty((2, m), dtype=lines.dtype)
    line_fail = np.full(m, k_slots, dtype=np.int64)
    proj = np.empty((k_slots, 4, 1), dtype=lines.dtype)
    keep = np.empty((k_slots, 1), dtype=np.bool_)
    for row in range(m):
        r = radius[row]
        radius_sq = r * r
        px, py = pref[0, row], pref[1, row]
        pref_sq = px * px + py * py
        if pref_sq > radius_sq:
            inv = one / np.sqrt(pref_sq)
            x, y = (px * inv) * r, (py * inv) * r
        else:
            x, y = px, py
        if alive[row]:
            for k in range(k_slots):
                if valid[k, row] and _violation(lines, k, row, x, y) > 0.0:
                    ok, nx, ny = _lp1(lines, valid, row, k, radius_sq, px, py, False, eps)
                    if not ok:
                        line_fail[row] = k
                        break
                    x, y = nx, ny
        begin = line_fail[row]
        if begin < k_slots:  # linearProgram3 from the line the 2-D program failed on
            distance = x - x
            for i in range(begin, k_slots):
                if not (valid[i, row] and _violation(lines, i, row, x, y) > distance):
                    continue
                dix, diy = lines[i, 0, row], lines[i, 1, row]
                pix, piy = lines[i, 2, row], lines[i, 3, row]
                for j in range(k_slots):  # projLines: obstacle lines as they are, then ...
                    keep[j, 0] = False
                    if j < k_obst:
                        if valid[j, row]:
                            for c in range(4):
                                proj[j, c, 0] = lines[j, c, row]
                            keep[j, 0] = True
                        continue
                    if j >= i or not valid[j, row]:
                        continue
                    # ... the agent lines j < i projected onto line i.
                    djx, djy = lines[j, 0, row], lines[j, 1, row]
                    pjx, pjy = lines[j, 2, row], lines[j, 3, row]
                    determinant = dix * djy - diy * djx
                    parallel = abs(determinant) <= eps
                    if parallel and (dix * djx + diy * djy) > 0.0:
                        continue  # same direction: adds nothing
                    ex, ey = djx - dix, djy - diy
                    e_len_sq = ex * ex + ey * ey
                    if not e_len_sq > 0.0:
                        continue
                    inv_e = one / np.sqrt(e_len_sq)
                    proj[j, 0, 0], proj[j, 1, 0] = ex * inv_e, ey * inv_e
                    if parallel:
                        proj[j, 2, 0], proj[j, 3, 0] = half * (pix + pjx), half * (piy + pjy)
                    else:
                        s = (djx * (piy - pjy) - djy * (pix - pjx)) / determinant
                        proj[j, 2, 0], proj[j, 3, 0] = pix + s * dix, piy + s * diy
                    keep[j, 0] = True
                # linearProgram2 in direction mode along line i's left normal.
                ox, oy = -diy, dix
                cx, cy = ox * r, oy * r
                ok = True
                for k in range(k_slots if k_obst else k_slots - 1):
                    if keep[k, 0] and _violation(proj, k, 0, cx, cy) > 0.0:
                        ok, nx, ny = _lp1(proj, keep, 0, k, radius_sq, ox, oy, True, eps)
                        if not ok:
                            break
                        cx, cy = nx, ny
                if ok:  # else the previous result (RVO2: "should in principle not happen")
                    x, y = cx, cy
                distance = _violation(lines, i, row, x, y)
        res[0, row], res[1, row] = x, y
    return res, line_fail


if numba is not None:
    _tree_key = numba.njit(cache=True, error_model="numpy")(_tree_key)
    _normalized = numba.njit(cache=True, error_model="numpy")(_normalized)
    _leg = numba.njit(cache=True, error_model="numpy")(_leg)
    _edge_line = numba.njit(cache=True, error_model="numpy")(_edge_line)
    _kernel = numba.njit(cache=True, error_model="numpy")(_kernel)
    _lp1 = numba.njit(cache=True, error_model="numpy")(_lp1)
    _violation = numba.njit(cache=True, error_model="numpy")(_violation)
    _solve = numba.njit(cache=True, error_model="numpy")(_solve)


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
    returns, same bits), one compiled loop per agent. CPU tensors only."""
    if numba is None:
        raise RuntimeError("the obstacle ORCA kernel needs numba: pip install numba")
    if positions.device.type != "cpu":
        raise ValueError(f"positions: the numba kernel runs on the CPU, got {positions.device}")
    b, n, _ = positions.shape
    m = b * n
    dtype = positions.dtype
    obst = obst.expand(b)
    if m == 0:
        none = torch.zeros((0, m), dtype=torch.bool)
        return positions.new_zeros((0, 4, m)), none, active.new_zeros((b, n), dtype=torch.long)
    th = torch.tensor(time_horizon_obst, dtype=dtype)
    inv_th = 1.0 / th  # RVO2: 1.0F / timeHorizonObst_
    const = torch.stack(
        (th, inv_th, torch.tensor(-RVO_EPSILON, dtype=dtype), th / th, torch.tensor(torch.inf))
    ).to(dtype)
    shared = _shared(obst)
    table = _edge_table(obst)[0]
    per_env = shared.batch_size
    lines, counts, num_neighbors = _kernel(
        *map(_array, (table, shared.valid, shared.path_node, shared.path_side)),
        per_env,
        n,
        _array(positions, m, 2),
        _array(velocities, m, 2),
        _array(radii, m),
        _array(max_speeds, m),
        _array(active, m),
        _array(const),
    )
    slots = torch.arange(lines.shape[0])[:, None]
    pushed = slots < torch.from_numpy(counts)[None]
    return torch.from_numpy(lines), pushed, torch.from_numpy(num_neighbors).reshape(b, n)


def solve(lines: Tensor, valid: Tensor, radius: Tensor, pref: Tensor, alive: Tensor, k_obst: int):
    """:func:`casn_marl.orca._lp2_closest`, then :func:`casn_marl.orca._lp3` on the rows
    it failed (the same bits), one compiled loop per row.

    Args:
        lines: ``[K, 4, M]`` ORCA lines, the first ``k_obst`` slots obstacle lines.
        valid: ``[K, M]`` bool.
        radius: ``[M]`` max speeds.
        pref: ``[2, M]`` preferred velocities.
        alive: ``[M]`` bool, rows to solve (the others keep the initial result).

    Returns:
        ``(result [2, M], line_fail [M])``: ``line_fail`` is the line the 2-D program failed
        on (``K`` where it succeeded).
    """
    dtype = lines.dtype
    const = torch.tensor([RVO_EPSILON, 1.0, 0.5], dtype=dtype)
    res, line_fail = _solve(
        *map(_array, (lines, valid, radius, pref, alive)), int(k_obst), _array(const)
    )
    return torch.from_numpy(res), torch.from_numpy(line_fail)
