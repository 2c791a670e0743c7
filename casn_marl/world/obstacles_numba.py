"""The robot's obstacle geometry as compiled loops (numba): an opt-in accelerator.

:func:`obstacle_separation` and :func:`obstacle_rows` return what the functions of the same
names in :mod:`casn_marl.world.obstacles` return, bit for bit
(``tests/world/test_obstacles_numba.py`` pins them), for one robot per env (leading dims
``[B]``) in float32 on the CPU. Those functions define the rules and dispatch here when
their :class:`~casn_marl.world.obstacles.Obstacles` ask for it (``kernel="numba"``, which
:class:`~casn_marl.world.host.HostCrowdWorld` sets): at ``B = 4096`` the torch version is
some forty tensor calls over ``[B, 4, S, 2]``, each one a pass through memory, where a loop
per (env, segment) keeps its dozen numbers in registers.

The bits: elementwise float32 arithmetic as the torch code does it, without fast-math,
and torch's 2-norm of a pair, which is ``sqrt(fma(y, y, x * x))`` (one rounding for the
sum, an LLVM ``fma``) where its operand is contiguous, as every one here is.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["available", "fits", "obstacle_separation", "obstacle_rows"]

try:
    import numba
    from numba import types
    from numba.extending import intrinsic
except ImportError:  # pragma: no cover - the optional dependency
    numba = None


def available() -> bool:
    """Whether numba is installed (the kernels can run)."""
    return numba is not None


def fits(robot_position, obstacles) -> bool:
    """Whether the kernels take these operands: one robot per env ``[B, 2]`` against
    segments ``[B, S, 2, 2]``, float32 on the CPU (torch tensors or numpy arrays)."""
    seg = obstacles.segments
    if numba is None or robot_position.ndim != 2 or seg.ndim != 4:
        return False
    if isinstance(robot_position, torch.Tensor):
        ok = robot_position.device.type == "cpu" and seg.device.type == "cpu"
        ok = ok and not robot_position.requires_grad
        if not (ok and robot_position.dtype == torch.float32 and seg.dtype == torch.float32):
            return False
    elif robot_position.dtype != np.float32 or seg.dtype != np.float32:
        return False
    return seg.shape[0] == robot_position.shape[0] and tuple(seg.shape[2:]) == (2, 2)


def _fma(a, b, c):  # replaced by the intrinsic below
    return a * b + c


def _norm(x, y):
    """torch's ``vector_norm`` of a contiguous pair ``(x, y)``."""
    return np.sqrt(_fma(y, y, x * x))


def _closest(px, py, ax, ay, bx, by, eps, zero, one):
    """The closest point of segment ``a -> b`` to ``p``, as
    :func:`~casn_marl.world.obstacles._closest_on_segment`."""
    dx, dy = bx - ax, by - ay
    dd = dx * dx + dy * dy
    t = ((px - ax) * dx + (py - ay) * dy) / max(dd, eps)
    t = min(max(t, zero), one)
    return ax + t * dx, ay + t * dy


def _point_segment(px, py, ax, ay, bx, by, eps, zero, one):
    """:func:`~casn_marl.world.obstacles.point_segment_distance` for one point and one
    segment."""
    cx, cy = _closest(px, py, ax, ay, bx, by, eps, zero, one)
    return _norm(px - cx, py - cy)


def _separation_kernel(rp, rv, rr, seg, mask, dt, eps, out):
    """:func:`obstacle_separation` on arrays: ``out [B, S]``."""
    zero, one, inf = eps - eps, eps / eps, np.float32(np.inf)
    for i in range(rp.shape[0]):
        p0x, p0y = rp[i, 0], rp[i, 1]
        p1x, p1y = p0x + rv[i, 0] * dt, p0y + rv[i, 1] * dt
        pathx, pathy = p1x - p0x, p1y - p0y
        for j in range(seg.shape[1]):
            if not mask[i, j]:
                out[i, j] = inf
                continue
            ax, ay, bx, by = seg[i, j, 0, 0], seg[i, j, 0, 1], seg[i, j, 1, 0], seg[i, j, 1, 1]
            ex, ey = bx - ax, by - ay
            side_a = pathx * (ay - p0y) - pathy * (ax - p0x)
            side_b = pathx * (by - p0y) - pathy * (bx - p0x)
            turn_0 = ex * (p0y - ay) - ey * (p0x - ax)
            turn_1 = ex * (p1y - ay) - ey * (p1x - ax)
            if side_a * side_b < zero and turn_0 * turn_1 < zero:
                gap = zero
            else:
                gap = min(
                    min(
                        _point_segment(p0x, p0y, ax, ay, bx, by, eps, zero, one),
                        _point_segment(p1x, p1y, ax, ay, bx, by, eps, zero, one),
                    ),
                    min(
                        _point_segment(ax, ay, p0x, p0y, p1x, p1y, eps, zero, one),
                        _point_segment(bx, by, p0x, p0y, p1x, p1y, eps, zero, one),
                    ),
                )
            out[i, j] = gap - rr[i]


def _rows_kernel(rp, rr, c, s, seg, mask, eps, rows, row_mask, key, order):
    """:func:`obstacle_rows` on arrays: ``rows [B, K, C]`` (zeroed) and ``row_mask
    [B, K]`` (False) filled; ``key [K]``, ``order [K]`` scratch."""
    zero, one, inf = eps - eps, eps / eps, np.float32(np.inf)
    n_seg, k = seg.shape[1], rows.shape[1]
    for i in range(rp.shape[0]):
        px, py = rp[i, 0], rp[i, 1]
        # The k nearest, as the first k of a stable sort: an insertion into the k kept,
        # a later segment after an equal distance.
        kept = 0
        for j in range(n_seg):
            ax, ay, bx, by = seg[i, j, 0, 0], seg[i, j, 0, 1], seg[i, j, 1, 0], seg[i, j, 1, 1]
            cx, cy = _closest(px, py, ax, ay, bx, by, eps, zero, one)
            d = _norm(cx - px, cy - py) if mask[i, j] else inf
            if kept < k:
                q = kept - 1
                kept += 1
            elif d < key[k - 1]:
                q = k - 2
            else:
                continue
            while q >= 0 and key[q] > d:
                order[q + 1], key[q + 1] = order[q], key[q]
                q -= 1
            order[q + 1], key[q + 1] = j, d
        for q in range(kept):
            j = order[q]
            if not mask[i, j]:
                continue
            ax, ay, bx, by = seg[i, j, 0, 0], seg[i, j, 0, 1], seg[i, j, 1, 0], seg[i, j, 1, 1]
            cx, cy = _closest(px, py, ax, ay, bx, by, eps, zero, one)
            x, y = cx - px, cy - py
            rows[i, q, 0] = x * c[i] + y * s[i]
            rows[i, q, 1] = y * c[i] - x * s[i]
            rows[i, q, 5] = key[q]
            rows[i, q, 6] = rr[i]
            row_mask[i, q] = True


if numba is not None:

    @intrinsic
    def _fma_intrinsic(typingctx, a, b, c):
        """A fused multiply-add in float32 (LLVM's ``fma``: one rounding)."""
        sig = types.float32(types.float32, types.float32, types.float32)
        return sig, lambda context, builder, signature, args: builder.fma(*args)

    _jit = numba.njit(cache=True, error_model="numpy")
    _fma = _fma_intrinsic
    _norm, _closest, _point_segment = _jit(_norm), _jit(_closest), _jit(_point_segment)
    _separation_kernel, _rows_kernel = _jit(_separation_kernel), _jit(_rows_kernel)


def _host(x) -> np.ndarray:
    """``x`` (tensor or array) as a C-contiguous numpy array: one layout per kernel."""
    if isinstance(x, torch.Tensor):
        x = x.detach().numpy()
    return np.ascontiguousarray(x)


def _like(out: np.ndarray, like):
    return torch.from_numpy(out) if isinstance(like, torch.Tensor) else out


def obstacle_separation(robot_position, robot_velocity, robot_radius, obstacles, dt: float):
    """:func:`casn_marl.world.obstacles.obstacle_separation` for operands that
    :func:`fits`: ``[B, S]``, the same bits."""
    b, n_seg = obstacles.segments.shape[:2]
    out = np.empty((b, n_seg), dtype=np.float32)
    _separation_kernel(
        _host(robot_position), _host(robot_velocity), _host(robot_radius),
        _host(obstacles.segments), _host(obstacles.mask), np.float32(dt), np.float32(1e-12),
        out,
    )  # fmt: skip
    return _like(out, robot_position)


def obstacle_rows(robot_position, robot_radius, c, s, obstacles, k: int, type_columns: bool):
    """:func:`casn_marl.world.obstacles.obstacle_rows` for operands that :func:`fits`:
    ``(rows [B, k, 7 or 11], mask [B, k])``, the same bits."""
    b, n_seg = obstacles.segments.shape[:2]
    rows = np.zeros((b, k, 11 if type_columns else 7), dtype=np.float32)
    mask = np.zeros((b, k), dtype=np.bool_)
    if k == 0:  # no row: nothing to rank (the kernel's insertion needs one slot)
        return _like(rows, robot_position), _like(mask, robot_position)
    _rows_kernel(
        _host(robot_position), _host(robot_radius), _host(c), _host(s),
        _host(obstacles.segments), _host(obstacles.mask), np.float32(1e-12), rows, mask,
        np.empty(k, dtype=np.float32), np.empty(k, dtype=np.int64),
    )  # fmt: skip
    return _like(rows, robot_position), _like(mask, robot_position)
