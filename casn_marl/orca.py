"""Batched ORCA (RVO2) velocities for crowds of agents, in torch.

A vectorised re-implementation of one RVO2 ``doStep`` velocity computation
(``snape/RVO2``, ``src/Agent.cpp``: ``computeNeighbors`` then ``computeNewVelocity``) for
agent-agent ORCA, and (eager only) with RVO2's static polygon obstacles, whose geometry and
lines :mod:`casn_marl.orca_obstacles` computes. The arithmetic follows RVO2 operation by operation (same
association, reciprocal-then-multiply where RVO2 divides a vector by a scalar, correctly
rounded square roots, no fused multiply-adds), so float32 results reproduce RVO2's float32
results, in practice bit for bit.

Two implementations of the same algorithm, checked against each other and against RVO2:

* eager (default): the ``[B, N]`` agents are flattened to ``M = B * N`` rows with up to
  ``K = min(max_neighbors, N - 1)`` ORCA lines each, stored slot-major as ``[K, 4, M]``
  (direction x, y, point x, y) in RVO2's order (neighbours by ascending distance).
  ``linearProgram2`` is a Python loop over the ``K`` slots in which only the rows whose
  current result violates that slot's line are gathered, solved (``linearProgram1``) and
  scattered back; ``linearProgram3`` runs, compacted, on the rows where that fails.
* row-wise (``compile=True``): the same steps as straight-line elementwise code per row
  (loops over slots unrolled, branches as selects), which ``torch.compile`` fuses into a
  few vectorised loops over rows.

Eager selections between two computed branches use ``torch.lerp`` with a 0/1 weight (exact
for finite operands) rather than ``torch.where``, whose CPU kernel is branchy and an order
of magnitude slower on unpredictable masks.
"""

from __future__ import annotations

import numbers
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["OrcaInfo", "orca_velocities", "RVO_EPSILON"]

RVO_EPSILON = 1e-5
"""RVO2's ``RVO_EPSILON`` (``Vector2.cc``): ``|det|`` at or below it means parallel lines."""

_INF = float("inf")
_BIG = 1e30  # beyond any line parameter t (|numerator| / RVO_EPSILON), finite in float32


class OrcaInfo(NamedTuple):
    """Per-agent diagnostics of one :func:`orca_velocities` call.

    Attributes:
        num_neighbors: ``[B, N]`` int64, the agent neighbours RVO2 considers (0 for
            inactive slots).
        num_lines: ``[B, N]`` int64, ORCA lines in use. Equal to ``num_neighbors`` except
            for an exactly coincident neighbour with identical velocity, whose line is
            undefined (RVO2 builds a NaN line, which none of its comparisons ever act on).
        needed_lp3: ``[B, N]`` bool, the 2-D linear program was infeasible and
            ``linearProgram3`` (least violation of the ORCA lines) gave the velocity.
    """

    num_neighbors: Tensor
    num_lines: Tensor
    needed_lp3: Tensor


# --------------------------------------------------------------------------------------
# public API and dispatch (eager, or the compiled row-wise path)
# --------------------------------------------------------------------------------------


def orca_velocities(
    positions: Tensor,
    velocities: Tensor,
    pref_velocities: Tensor,
    radii: Tensor,
    max_speeds: Tensor,
    active: Tensor,
    *,
    time_step: float,
    neighbor_dist: float = 10.0,
    max_neighbors: int = 10,
    time_horizon: float = 5.0,
    return_info: bool = False,
    compile: bool = False,
    obstacles=None,
    time_horizon_obst: float = 5.0,
    solve: int | None = None,
    kernel: str = "torch",
) -> Tensor | tuple[Tensor, OrcaInfo]:
    """New velocities of one RVO2 ``doStep`` (agent-agent ORCA, optionally with static
    polygon obstacles), batched.

    For every active agent this computes what RVO2's ``Agent::computeNewVelocity`` stores
    as ``newVelocity_``: the ``max_neighbors`` nearest other active agents closer than
    ``neighbor_dist`` each give an ORCA half-plane (time horizon ``time_horizon``, or
    ``time_step`` when already overlapping); the velocity closest to the preferred one
    inside all of them and the ``max_speeds`` disc is chosen (``linearProgram2``), or, when
    they are infeasible, the one violating them least (``linearProgram3``). Positions are
    not advanced.

    In float32 the arithmetic follows RVO2 operation by operation, so results agree with
    RVO2 to rounding (in practice bit for bit). Two documented departures, both
    measure-zero: with more than 10 agents RVO2's k-d tree may order exactly tied
    neighbour distances differently (here the lower index comes first); and where RVO2
    would divide by an exactly zero length (a coincident neighbour with identical
    velocity) its NaN line, which RVO2's comparisons never act on, is dropped. Outputs are
    finite for finite inputs.

    Args:
        positions: ``[B, N, 2]`` agent positions, float32 or float64; sets dtype and device.
        velocities: ``[B, N, 2]`` current velocities.
        pref_velocities: ``[B, N, 2]`` preferred velocities.
        radii: ``[B, N]`` agent radii.
        max_speeds: ``[B, N]`` maximum speeds.
        active: ``[B, N]`` bool. Inactive slots are not seen as neighbours and get a zero
            velocity.
        time_step: RVO2 ``timeStep`` (s), > 0; used for overlapping agents.
        neighbor_dist: RVO2 ``neighborDist``, > 0.
        max_neighbors: RVO2 ``maxNeighbors``, >= 0.
        time_horizon: RVO2 ``timeHorizon`` (s), > 0.
        return_info: also return an :class:`OrcaInfo`.
        compile: use the ``torch.compile``'d row-wise formulation (same results; several
            times faster for large batches, but the first call for each ``N``,
            ``max_neighbors``, dtype and device compiles for a minute or more; later
            processes reuse inductor's on-disk cache).
        obstacles: an :class:`~casn_marl.orca_obstacles.ObstacleSet` of batch ``B`` or 1
            (static polygons, RVO2's obstacle model), or None.
        time_horizon_obst: RVO2 ``timeHorizonObst`` (s) for the obstacles.
        solve: with obstacles, only the first ``solve`` agents' velocities are wanted: the
            others are seen as neighbours only, get no lines of their own and a zero
            velocity (and no obstacle neighbours in the info). The wanted rows keep
            their bits. None: every agent's.
        kernel: what solves the ORCA with obstacles (their lines, the agent lines and
            both programs): ``"torch"`` (the definition) or ``"numba"``
            (:mod:`casn_marl.orca_numba`, compiled loops per agent: the same bits,
            several times faster; CPU and float32 only, needs numba). No effect
            without obstacles.

    Returns:
        ``[B, N, 2]`` new velocities in the dtype of ``positions``; with ``return_info``,
        a tuple ``(velocities, OrcaInfo)``.

    Raises:
        ValueError: a wrong shape, dtype or device (the message names the argument and
            the expected and actual shapes), a NaN or infinite input of an active agent,
            a negative radius or max speed of an active agent (the message names the
            argument, the ``[b, i]`` and the value), a non-positive ``time_step``,
            ``time_horizon`` or ``neighbor_dist``, or a negative ``max_neighbors``.
            Inactive slots are not checked: they are never read.
    """
    _validate(positions, velocities, pref_velocities, radii, max_speeds, active)
    _check_values(positions, velocities, pref_velocities, radii, max_speeds, active)
    time_step = _check_positive("time_step", time_step)
    time_horizon = _check_positive("time_horizon", time_horizon)
    neighbor_dist = _check_positive("neighbor_dist", neighbor_dist)
    max_neighbors = _check_max_neighbors(max_neighbors)
    if solve is not None and (isinstance(solve, bool) or not isinstance(solve, int) or solve < 0):
        raise ValueError(f"solve: expected a non-negative int or None, got {solve!r}")
    check_kernel(kernel, positions.device, positions.dtype)
    if obstacles is not None:
        return _orca_obstacles(
            obstacles, positions, velocities, pref_velocities, radii, max_speeds, active,
            time_step, neighbor_dist, max_neighbors, time_horizon, time_horizon_obst,
            return_info, compile, solve, kernel,
        )  # fmt: skip
    return _orca(
        positions, velocities, pref_velocities, radii, max_speeds, active, time_step,
        neighbor_dist, max_neighbors, time_horizon, return_info,
        "compiled" if compile else "eager",
    )  # fmt: skip


def _orca_obstacles(
    obstacles, positions, velocities, pref_velocities, radii, max_speeds, active,
    time_step, neighbor_dist, max_neighbors, time_horizon, time_horizon_obst, return_info,
    compile, solve=None, kernel="torch",
):  # fmt: skip
    """:func:`orca_velocities` with obstacles (eager only)."""
    if compile:
        raise ValueError("compile: the compiled ORCA has no obstacles; use compile=False")
    obstacles = check_obstacles(obstacles, positions)
    time_horizon_obst = _check_positive("time_horizon_obst", time_horizon_obst)
    out, _, needed_lp3, num_neighbors, num_lines = orca_with_obstacles(
        obstacles, positions, velocities, pref_velocities, radii, max_speeds, active,
        time_step, neighbor_dist, max_neighbors, time_horizon, time_horizon_obst, solve,
        kernel, info=return_info,
    )  # fmt: skip
    if return_info:
        return out, OrcaInfo(num_neighbors, num_lines, needed_lp3)
    return out


def _orca(
    positions, velocities, pref_velocities, radii, max_speeds, active, time_step,
    neighbor_dist, max_neighbors, time_horizon, return_info, mode,
):  # fmt: skip
    """:func:`orca_velocities` on validated inputs; ``mode`` is ``"eager"`` (vectorised,
    row-compacted), ``"rowwise"`` (the compile path's formulation, run eagerly: for tests)
    or ``"compiled"``."""
    dtype = positions.dtype
    b, n, _ = positions.shape
    m = b * n
    k = min(max_neighbors, n - 1) if n > 0 else 0
    one = torch.tensor(1.0, dtype=dtype)
    inv_th = float(one / _in_dtype(time_horizon, dtype))  # RVO2: 1.0F / timeHorizon_
    inv_ts = float(one / _in_dtype(time_step, dtype))
    nd = torch.tensor(neighbor_dist, dtype=dtype)
    range_sq = float(nd * nd)  # RVO2: neighborDist_ * neighborDist_
    radius = max_speeds.reshape(m)

    if mode != "eager" and (n > 16 or m == 0):
        mode = "eager"  # the sorting network grows as N^2; nothing to compile when empty
    if mode == "eager":
        lines, valid, res, line_fail, num_neighbors, num_lines = _dense_eager(
            positions, velocities, pref_velocities, radii, max_speeds, active,
            k, range_sq, inv_th, inv_ts,
        )  # fmt: skip
        lp3 = _lp3
    else:
        pad = _MIN_DYNAMIC - b if mode == "compiled" and b < _MIN_DYNAMIC else 0
        agents = torch.cat(
            (positions, velocities, radii[..., None], max_speeds[..., None], pref_velocities), -1
        )
        active_t = active
        if pad:
            agents = torch.cat((agents, agents.new_zeros((pad, n, 8))))
            active_t = torch.cat((active, active.new_zeros((pad, n))))
        agents = agents.permute(2, 1, 0).contiguous()  # [8, N, B]
        active_t = active_t.t().contiguous()
        dense = _compiled("dense") if mode == "compiled" else _dense_rowwise
        lines, valid, res, line_fail, num_neighbors, num_lines = dense(
            agents, active_t, k, range_sq, inv_th, inv_ts
        )
        radius = agents[5].reshape(-1)
        lp3 = _compiled("lp3") if mode == "compiled" else _lp3_rowwise

    needed_lp3 = line_fail < k
    rows3 = torch.nonzero(needed_lp3).squeeze(1)
    if mode == "compiled" and 0 < rows3.numel() < _MIN_DYNAMIC:  # repeat a row
        rows3 = torch.cat((rows3, rows3[:1].expand(_MIN_DYNAMIC - rows3.numel())))
    if rows3.numel():
        res3 = lp3(
            _take_rows(lines, rows3), valid.index_select(1, rows3),
            line_fail.index_select(0, rows3), radius.index_select(0, rows3),
            res.index_select(1, rows3),
        )  # fmt: skip
        res = res.index_copy(1, rows3, res3)

    if mode == "eager":
        out = res.t().reshape(b, n, 2)
    else:  # rows were self-major, [N, B + pad]
        out = res.reshape(2, n, -1).permute(2, 1, 0)[:b]
        line_fail = line_fail.reshape(n, -1).t()[:b].reshape(-1)
        needed_lp3 = line_fail < k
        num_neighbors = num_neighbors.t()[:b]
        num_lines = num_lines.t()[:b]
    out = torch.where(active[..., None], out, 0.0)
    if return_info:
        return out, OrcaInfo(num_neighbors, num_lines, needed_lp3.reshape(b, n))
    return out


_COMPILED: dict[str, object] = {}
# Compiled with dynamic shapes, a batch or row count is padded to at least this: sizes 0 and
# 1, and (by "duck sizing") sizes equal to a static one (N, K, 8, 4, 2) at first trace,
# would be specialised and recompile later.
_MIN_DYNAMIC = 17


def _compiled(name: str):
    """The torch.compile'd row-wise functions, built on first use."""
    if name not in _COMPILED:
        # One fused loop per linear program needs fusion groups far above the default 64.
        options = {"max_fusion_size": 100_000}
        fn = {"dense": _dense_rowwise, "lp3": _lp3_rowwise}[name]
        _COMPILED[name] = torch.compile(fn, dynamic=True, options=options)
    return _COMPILED[name]


# --------------------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------------------


def _shape_str(shape) -> str:
    return "[" + ", ".join(str(int(s)) for s in shape) + "]"


def _check_tensor(name: str, t, expected: tuple, ref: Tensor, *, is_bool: bool = False) -> None:
    if not isinstance(t, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if tuple(t.shape) != tuple(expected):
        raise ValueError(
            f"{name}: expected shape {_shape_str(expected)}, got {_shape_str(t.shape)}"
        )
    if t.device != ref.device:
        raise ValueError(
            f"{name}: expected device {ref.device} (that of positions), got {t.device}"
        )
    if is_bool:
        if t.dtype != torch.bool:
            raise ValueError(f"{name}: expected dtype torch.bool, got {t.dtype}")
    elif t.dtype != ref.dtype:
        raise ValueError(f"{name}: expected dtype {ref.dtype} (that of positions), got {t.dtype}")


def _check_positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: expected a positive number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive number, got {value!r}") from None
    if not 0.0 < v < _INF:  # also rejects NaN
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return v


def _check_max_neighbors(value) -> int:
    if isinstance(value, bool):
        raise ValueError(f"max_neighbors: expected an int >= 0, got {value!r}")
    try:
        as_int = int(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"max_neighbors: expected an int >= 0, got {value!r}") from None
    if as_int != value or as_int < 0:
        raise ValueError(f"max_neighbors: expected an int >= 0, got {value!r}")
    return as_int


def _validate(positions, velocities, pref_velocities, radii, max_speeds, active) -> None:
    if not isinstance(positions, Tensor):
        raise ValueError(f"positions: expected a torch.Tensor, got {type(positions).__name__}")
    if positions.dim() != 3 or positions.shape[-1] != 2:
        raise ValueError(f"positions: expected shape [B, N, 2], got {_shape_str(positions.shape)}")
    if positions.dtype not in (torch.float32, torch.float64):
        raise ValueError(
            f"positions: expected dtype torch.float32 or torch.float64, got {positions.dtype}"
        )
    b, n, _ = positions.shape
    _check_tensor("velocities", velocities, (b, n, 2), positions)
    _check_tensor("pref_velocities", pref_velocities, (b, n, 2), positions)
    _check_tensor("radii", radii, (b, n), positions)
    _check_tensor("max_speeds", max_speeds, (b, n), positions)
    _check_tensor("active", active, (b, n), positions, is_bool=True)


def _check_values(positions, velocities, pref_velocities, radii, max_speeds, active) -> None:
    """Active agents' inputs are finite and their radii and max speeds non-negative.

    Inactive slots are never read, so they may hold anything (padding). The fast path is
    one sum per argument and one host sync: a finite total and non-negative minima mean
    every slot is valid. Otherwise the exact check (active slots only) names the argument,
    the first offending ``[b, i]`` and its value.
    """
    if positions.numel() == 0:
        return
    total = positions.sum() + velocities.sum() + pref_velocities.sum() + radii.sum()
    total = total + max_speeds.sum()
    if bool(torch.isfinite(total) & (torch.minimum(radii.amin(), max_speeds.amin()) >= 0)):
        return
    act = active[..., None]
    bad = [
        (~torch.isfinite(positions) & act).flatten(1).any(1),
        (~torch.isfinite(velocities) & act).flatten(1).any(1),
        (~torch.isfinite(pref_velocities) & act).flatten(1).any(1),
        (~((radii >= 0) & (radii < _INF)) & active).any(1),
        (~((max_speeds >= 0) & (max_speeds < _INF)) & active).any(1),
    ]
    if not bool(torch.stack(bad).any()):
        return  # only inactive slots (never read) or a finite sum that overflowed
    names = ("positions", "velocities", "pref_velocities", "radii", "max_speeds")
    tensors = (positions, velocities, pref_velocities, radii, max_speeds)
    for name, t, rows in zip(names, tensors, bad):
        if not bool(rows.any()):
            continue
        b = int(rows.nonzero()[0])
        if t.dim() == 3:
            agents = (~torch.isfinite(t[b])).any(-1) & active[b]
            what = "finite values"
        else:
            agents = ~((t[b] >= 0) & (t[b] < _INF)) & active[b]
            what = "finite values >= 0"
        i = int(agents.nonzero()[0])
        raise ValueError(
            f"{name}: expected {what} for active agents, got {t[b, i].tolist()} at [{b}, {i}]"
        )


def _in_dtype(x: float, dtype: torch.dtype) -> float:
    """``x`` rounded to ``dtype``: Python-scalar arithmetic on tensors then matches C++."""
    return float(torch.tensor(x, dtype=dtype))


# --------------------------------------------------------------------------------------
# exact elementwise helpers
# --------------------------------------------------------------------------------------


def _compiling() -> bool:
    return torch.compiler.is_compiling()


def _sqrt(x: Tensor) -> Tensor:
    """Correctly rounded square root, as C's ``std::sqrt``.

    torch's eager CPU ``sqrt`` is accurate to about half an ulp but not always correctly
    rounded, which would flip the last bit against RVO2 in ~1% of float32 results. A
    float32 square root computed in float64 and rounded back is exact (53 >= 2 * 24 + 2).
    Compiled (inductor) code calls the exact hardware/libm square root directly.
    """
    if x.dtype == torch.float32 and not _compiling():
        return torch.sqrt(x.double()).float()
    return torch.sqrt(x)


def _gt(a: Tensor, b) -> Tensor:
    """``a > b`` as a 0/1 tensor of ``a``'s dtype (cheaper than a bool mask on CPU)."""
    if _compiling():
        return (a > b).to(a.dtype)
    return torch.gt(a, b, out=torch.empty_like(a))


def _ge(a: Tensor, b) -> Tensor:
    """``a >= b`` as a 0/1 tensor of ``a``'s dtype."""
    if _compiling():
        return (a >= b).to(a.dtype)
    return torch.ge(a, b, out=torch.empty_like(a))


def _le(a: Tensor, b) -> Tensor:
    """``a <= b`` as a 0/1 tensor of ``a``'s dtype."""
    if _compiling():
        return (a <= b).to(a.dtype)
    return torch.le(a, b, out=torch.empty_like(a))


def _pick(mask: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """``mask ? a : b`` for a 0/1 float ``mask``; exact when ``a`` and ``b`` are finite."""
    return torch.lerp(b, a, mask)


def _nonzero_safe(x: Tensor) -> Tensor:
    """``x`` with zeros replaced by ones (a guard for divisions whose result is unused)."""
    return x + _le(x.abs(), 0.0)


# --------------------------------------------------------------------------------------
# neighbours and ORCA lines
# --------------------------------------------------------------------------------------


def _neighbors(px: Tensor, py: Tensor, active: Tensor, k: int, range_sq: float):
    """RVO2's ``computeAgentNeighbors`` for every agent at once.

    Args:
        px, py: ``[B, N]`` positions.
        active: ``[B, N]`` bool.
        k: neighbour slots, ``min(max_neighbors, N - 1)``.
        range_sq: ``neighbor_dist ** 2`` rounded in the working dtype.

    Returns:
        ``(idx, seen)``, ``[K, M]`` each (slot-major): the neighbour's index within its
        environment by ascending distance (ties by index) and whether the slot holds a
        neighbour at all.
    """
    b, n = px.shape
    dx = px[:, None, :] - px[:, :, None]  # [B, N(self), N(other)]
    dy = py[:, None, :] - py[:, :, None]
    dsq = dx * dx + dy * dy  # RVO2's absSq(position_ - other): the same bits
    eye = torch.eye(n, dtype=torch.bool, device=px.device)
    seen = active[:, None, :] & ~eye & (dsq < range_sq)
    # RVO2's insertion sort keeps the K nearest; of equal distances the first visited (the
    # lower index while N <= 10 and its k-d tree is one leaf) stays first: a stable sort.
    if px.dtype == torch.float32 and n <= 16:
        # A float32 distance widened to float64 has 29 zero low bits: putting the index
        # there makes keys unique and ordered by (distance, index), so a plain min/max
        # sorting network (much cheaper than torch.sort on rows of 10) is exact.
        far = torch.tensor(2.0**1000, dtype=torch.float64, device=px.device)
        key = torch.where(seen, dsq.double(), far).view(torch.int64)
        key = key | torch.arange(n, device=px.device)
        keys = list(key.view(torch.float64).reshape(b * n, n).t().contiguous().unbind(0))
        for r in range(n):  # odd-even transposition
            for a in range(r % 2, n - 1, 2):
                keys[a], keys[a + 1] = (
                    torch.minimum(keys[a], keys[a + 1]),
                    torch.maximum(keys[a], keys[a + 1]),
                )
        key = torch.stack(keys[:k])  # [K, M]
        return (key.view(torch.int64) & 15), key < 2.0**1000
    dist_sq, idx = torch.sort(torch.where(seen, dsq, _INF), dim=-1, stable=True)
    return (idx[..., :k].reshape(b * n, k).t(), (dist_sq[..., :k] < _INF).reshape(b * n, k).t())


def _orca_line(
    rx,
    ry,
    dist_sq,
    rvx,
    rvy,
    vx,
    vy,
    r_comb,
    inv_th: float,
    inv_ts: float,
    out: Tensor | None = None,
):
    """ORCA half-plane of ``Agent::computeNewVelocity`` for one neighbour slot of each agent.

    The eager path calls it once for every slot of a small batch (the op count is the
    cost there) and slot by slot for a large one (its ~50 temporaries, ``[M]`` each, then
    stay in cache).

    Args:
        rx, ry: ``[M]`` relative position (other - self).
        dist_sq: ``[M]`` its squared length (finite).
        rvx, rvy: ``[M]`` relative velocity (self - other).
        vx, vy: ``[M]`` the agent's own velocity.
        r_comb: ``[M]`` combined radius.
        inv_th, inv_ts: ``1 / time_horizon`` and ``1 / time_step`` rounded as RVO2 does.
        out: optional ``[4, M]`` that receives direction x, y and point x, y.

    Returns:
        ``(dx, dy, qx, qy, defined)``, ``[M]`` each: direction and point of the line, and
        ``False`` where it is undefined (coincident agents with identical velocities:
        RVO2 divides 0 by 0 there and gets a NaN line that none of its tests act on).
        With ``out``, only ``defined``.
    """
    r_comb_sq = r_comb * r_comb
    collision_f = _le(dist_sq, r_comb_sq)  # RVO2: !(distSq > combinedRadiusSq)
    any_collision = True if _compiling() else bool(collision_f.any())

    # Vector from the cut-off centre to the relative velocity; when already overlapping the
    # cut-off circle is the one of time_step, not time_horizon.
    if any_collision:  # x * 1 + y * 0 is exact: no rounding from this blend
        inv = collision_f * inv_ts + (1.0 - collision_f) * inv_th
    else:
        inv = inv_th
    wx = rvx - inv * rx
    wy = rvy - inv * ry
    w_len_sq = wx * wx + wy * wy
    dot = wx * rx + wy * ry
    circle_f = _gt(-dot, 0.0) * _gt(dot * dot, r_comb_sq * w_len_sq)
    if any_collision:
        circle_f = torch.maximum(collision_f, circle_f)

    # One square root serves both branches: |w| on the cut-off circle, the leg length
    # sqrt(distSq - combinedRadiusSq) > 0 otherwise.
    root = _sqrt(_pick(circle_f, w_len_sq, dist_sq - r_comb_sq))

    # Cut-off circle: direction perpendicular to w, u to the circle along w.
    inv_w = 1.0 / _nonzero_safe(root)
    ux = wx * inv_w
    uy = wy * inv_w
    s = r_comb * inv - root
    c_ux = s * ux
    c_uy = s * uy

    # Legs. Left: rotate the relative position by +alpha; right: by -alpha and negate.
    # With leg_s = +-leg both are one expression, bit-identical to RVO2's two.
    inv_d = 1.0 / _nonzero_safe(dist_sq)
    left_f = _gt(rx * wy - ry * wx, 0.0)
    leg_s = root * (left_f + left_f - 1.0)
    l_dx = (rx * leg_s - ry * r_comb) * inv_d
    l_dy = (rx * r_comb + ry * leg_s) * inv_d
    rv_dot = rvx * l_dx + rvy * l_dy
    l_ux = rv_dot * l_dx - rvx
    l_uy = rv_dot * l_dy - rvy

    if any_collision:
        defined = (collision_f == 0.0) | (w_len_sq > 0.0)
    else:
        defined = torch.ones_like(rx, dtype=torch.bool)
    if out is not None:
        torch.lerp(l_dx, uy, circle_f, out=out[0])
        torch.lerp(l_dy, -ux, circle_f, out=out[1])
        torch.add(vx, 0.5 * _pick(circle_f, c_ux, l_ux), out=out[2])
        torch.add(vy, 0.5 * _pick(circle_f, c_uy, l_uy), out=out[3])
        return defined
    dx = _pick(circle_f, uy, l_dx)
    dy = _pick(circle_f, -ux, l_dy)
    qx = vx + 0.5 * _pick(circle_f, c_ux, l_ux)  # RVO2: velocity_ + 0.5F * u
    qy = vy + 0.5 * _pick(circle_f, c_uy, l_uy)
    return dx, dy, qx, qy, defined


# --------------------------------------------------------------------------------------
# linear programs
# --------------------------------------------------------------------------------------


def _lp1(lk: Tensor, lj: Tensor, jmask: Tensor, radius_sq: Tensor, opt: Tensor, direction: bool):
    """``linearProgram1``: the best point of line ``k`` within the earlier lines ``j``.

    Args:
        lk: ``[4, R]`` the line solved on (direction x, y, point x, y).
        lj: ``[J, 4, R]`` earlier lines (``J`` may be 0).
        jmask: ``[J, R]`` bool, which earlier lines exist.
        radius_sq: ``[R]`` squared max speed.
        opt: ``[2, R]`` optimisation velocity (closest-point mode) or direction.
        direction: optimise the direction rather than the closest point.

    Returns:
        ``(ok, result)``: ``[R]`` bool success and ``[2, R]`` result (unspecified where
        not ok).

    RVO2 stops at the first earlier line that empties the interval; here all earlier lines
    are applied at once. That is the same: the left bound only rises and the right bound
    only falls, so the interval ends empty iff it became empty at some line.
    """
    dkx, dky, pkx, pky = lk.unbind(0)
    dot = pkx * dkx + pky * dky
    disc = (dot * dot + radius_sq) - (pkx * pkx + pky * pky)
    ok = disc >= 0.0  # else the max-speed circle fully invalidates line k
    sq = _sqrt(disc.clamp(min=0.0))
    t_left = -dot - sq
    t_right = -dot + sq
    if lj.shape[0] > 0:
        djx, djy, pjx, pjy = lj.unbind(1)
        denom = dkx * djy - dky * djx
        numer = djx * (pky - pjy) - djy * (pkx - pjx)
        parallel = denom.abs() <= RVO_EPSILON
        ok = ok & ~(jmask & parallel & (numer < 0.0)).any(dim=0)
        t = numer / torch.where(parallel, 1.0, denom)  # parallel is rare: a cheap where
        # Lines that do not bound line k get a finite sentinel beyond any t (lerp with a 0/1
        # weight is exact; torch.where on these random masks is slow).
        bounding = (jmask & ~parallel).to(t.dtype)
        right = bounding * _ge(denom, 0.0)
        left = bounding - right
        big = torch.full_like(t, _BIG)
        t_right = torch.minimum(t_right, torch.lerp(big, t, right).amin(dim=0))
        t_left = torch.maximum(t_left, torch.lerp(-big, t, left).amax(dim=0))
        ok = ok & (t_left <= t_right)
    if direction:
        t = _pick(_gt(opt[0] * dkx + opt[1] * dky, 0.0), t_right, t_left)
    else:
        t = dkx * (opt[0] - pkx) + dky * (opt[1] - pky)
        # RVO2: t < tLeft ? tLeft : (t > tRight ? tRight : t); the same when tLeft <= tRight.
        t = torch.minimum(torch.maximum(t, t_left), t_right)
    return ok, torch.stack((pkx + t * dkx, pky + t * dky))


def _take_rows(t: Tensor, rows: Tensor) -> Tensor:
    """``t[..., rows]`` for a contiguous ``[..., R]`` tensor (2-D ``index_select`` is fastest)."""
    return t.reshape(-1, t.shape[-1]).index_select(1, rows).reshape(*t.shape[:-1], -1)


def _violation(line: Tensor, res: Tensor) -> Tensor:
    """RVO2's ``det(line.direction, line.point - result)``: > 0 means violated.

    Args:
        line: ``[4, R]`` one line per row.
        res: ``[2, R]`` results.

    Returns:
        ``[R]``.
    """
    return line[0] * (line[3] - res[1]) - line[1] * (line[2] - res[0])


def _lp2_closest(lines: Tensor, valid: Tensor, radius: Tensor, pref: Tensor, alive: Tensor):
    """``linearProgram2`` in closest-point mode for all ``M`` rows, row-compacted.

    Args:
        lines: ``[K, 4, M]`` ORCA lines.
        valid: ``[K, M]`` bool, lines that exist.
        radius: ``[M]`` max speeds.
        pref: ``[2, M]`` preferred velocities.
        alive: ``[M]`` bool, rows to solve (the others keep the initial result).

    Returns:
        ``(result, line_fail)``: ``[2, M]`` and ``[M]`` int64 index of the line the program
        failed on (``K`` on success, as RVO2's ``lines.size()``).
    """
    k_slots, _, m = lines.shape
    radius_sq = radius * radius
    pref_sq = pref[0] * pref[0] + pref[1] * pref[1]
    outside = pref_sq > radius_sq
    # RVO2: normalize(optVelocity) * radius, i.e. (v * (1 / |v|)) * radius.
    inv = 1.0 / torch.where(outside, _sqrt(pref_sq), 1.0)
    res = torch.where(outside, (pref * inv) * radius, pref)
    line_fail = torch.full((m,), k_slots, dtype=torch.long, device=lines.device)
    alive = alive.clone()
    for k in range(k_slots):
        viol = (_violation(lines[k], res) > 0.0) & valid[k] & alive
        rows = torch.nonzero(viol).squeeze(1)
        if rows.numel() == 0:
            continue
        lr = _take_rows(lines[: k + 1], rows)
        ok, new = _lp1(
            lr[k], lr[:k], valid[:k].index_select(1, rows),
            radius_sq.index_select(0, rows), pref.index_select(1, rows), direction=False,
        )  # fmt: skip
        res.index_copy_(1, rows, torch.where(ok, new, res.index_select(1, rows)))
        if not bool(ok.all()):
            line_fail.index_copy_(0, rows, torch.where(ok, k_slots, k))
            alive.index_copy_(0, rows, ok)
    return res, line_fail


def _lp3(
    lines: Tensor, valid: Tensor, begin: Tensor, radius: Tensor, res: Tensor, k_obst: int = 0
) -> Tensor:
    """``linearProgram3(lines, numObstLines, ...)`` on the rows whose 2-D program failed.

    RVO2 loops over the lines ``i >= begin``; for each line still violated by more than the
    current ``distance`` it solves a direction-mode ``linearProgram2`` over the lines
    ``j < i`` projected onto line ``i``. That program's result does not depend on the
    incoming result (it starts from ``optVelocity * radius``), so the candidate of every
    ``(i, row)`` is computed in one batch and only the cheap acceptance scan over ``i``
    is sequential. The first ``k_obst`` slots are obstacle lines, kept hard: every program
    takes them as they are (RVO2 copies them into ``projLines``) before the projected
    agent lines.

    Args:
        lines: ``[K, 4, R]`` ORCA lines of those rows (obstacle slots first).
        valid: ``[K, R]`` bool.
        begin: ``[R]`` int64, the line the 2-D program failed on.
        radius: ``[R]`` max speeds.
        res: ``[2, R]`` the 2-D program's result.
        k_obst: obstacle slots (0: none).

    Returns:
        ``[2, R]`` results.
    """
    k_slots, _, r_rows = lines.shape
    slot = torch.arange(k_slots, device=lines.device)[:, None]
    later = valid & (slot >= begin)  # [K, R]: lines the scan may act on
    pi, pr = torch.nonzero(later, as_tuple=True)  # (i, row) pairs, P of them
    p = pi.numel()

    # Projected lines [K(j), 4, P]: where lines i and j meet, along the bisector direction.
    lj = _take_rows(lines, pr)
    li = torch.gather(lj, 0, pi.view(1, 1, p).expand(1, 4, p))[0]  # [4, P]
    dix, diy, pix, piy = li.unbind(0)
    djx, djy, pjx, pjy = lj[k_obst:].unbind(1)
    determinant = dix * djy - diy * djx
    parallel = determinant.abs() <= RVO_EPSILON
    # Same direction: line j adds nothing to line i (RVO2 skips it); opposite: midpoint.
    keep = valid[k_obst:].index_select(1, pr) & (slot[k_obst:] < pi)
    keep = keep & ~(parallel & ((dix * djx + diy * djy) > 0.0))
    s = (djx * (piy - pjy) - djy * (pix - pjx)) / torch.where(parallel, 1.0, determinant)
    ex = djx - dix
    ey = djy - diy
    e_len_sq = ex * ex + ey * ey
    keep = keep & (e_len_sq > 0.0)
    inv_e = 1.0 / _sqrt(torch.where(keep, e_len_sq, 1.0))
    proj = torch.stack(
        (
            ex * inv_e,
            ey * inv_e,
            torch.where(parallel, 0.5 * (pix + pjx), pix + s * dix),
            torch.where(parallel, 0.5 * (piy + pjy), piy + s * diy),
        ),
        dim=1,
    )
    if k_obst:  # every obstacle line as it is, whatever i
        proj = torch.cat((lj[:k_obst], proj))
        keep = torch.cat((valid[:k_obst].index_select(1, pr), keep))

    # linearProgram2 in direction mode: maximise along the left normal of line i.
    rad = radius.index_select(0, pr)
    rad_sq = rad * rad
    opt = torch.stack((-diy, dix))
    cand = opt * rad
    failed = torch.zeros_like(pr, dtype=torch.bool)
    for k in range(k_slots if k_obst else k_slots - 1):
        viol = (_violation(proj[k], cand) > 0.0) & keep[k] & ~failed
        sub = torch.nonzero(viol).squeeze(1)
        if sub.numel() == 0:
            continue
        ps = _take_rows(proj[: k + 1], sub)
        ok, new = _lp1(
            ps[k], ps[:k], keep[:k].index_select(1, sub),
            rad_sq.index_select(0, sub), opt.index_select(1, sub), direction=True,
        )  # fmt: skip
        cand.index_copy_(1, sub, torch.where(ok, new, cand.index_select(1, sub)))
        failed.index_copy_(0, sub, ~ok)

    # Candidates per (i, row); a failed program keeps the previous result (RVO2: "should
    # in principle not happen", floating-point error).
    cand_all = torch.zeros((k_slots, r_rows, 2), dtype=res.dtype, device=res.device)
    cand_all[pi, pr] = cand.t()
    cand_ok = torch.zeros((k_slots, r_rows), dtype=torch.bool, device=res.device)
    cand_ok[pi, pr] = ~failed
    cand_all = cand_all.permute(0, 2, 1)  # [K, 2, R]

    distance = torch.zeros_like(res[0])
    for i in range(int(begin.min()), k_slots):
        act = later[i] & (_violation(lines[i], res) > distance)
        res = torch.where(act & cand_ok[i], cand_all[i], res)
        distance = torch.where(act, _violation(lines[i], res), distance)
    return res


# The eager path computes the ORCA lines of all neighbour slots in one call up to this many
# (slot, agent) pairs, and slot by slot beyond (see _dense_eager).
_ALL_SLOTS_AT_ONCE = 65536


# The eager path's whole call: neighbours, lines and linearProgram2 for every row.
def _dense_eager(
    positions, velocities, pref_velocities, radii, max_speeds, active,
    k: int, range_sq: float, inv_th: float, inv_ts: float,
):  # fmt: skip
    """Neighbours, ORCA lines and ``linearProgram2`` for all rows (eager, vectorised).

    Returns:
        ``(lines [K, 4, M], valid [K, M], res [2, M], line_fail [M], num_neighbors [B, N],
        num_lines [B, N])``.
    """
    lines, valid, num_neighbors, num_lines = _agent_lines_eager(
        positions, velocities, radii, active, k, range_sq, inv_th, inv_ts
    )
    m = positions.shape[0] * positions.shape[1]
    pref = pref_velocities.reshape(m, 2).t().contiguous()  # [2, M]
    res, line_fail = _lp2_closest(lines, valid, max_speeds.reshape(m), pref, active.reshape(m))
    return lines, valid, res, line_fail, num_neighbors, num_lines


def _agent_lines_eager(positions, velocities, radii, active, k, range_sq, inv_th, inv_ts):
    """The agent-agent ORCA lines of :func:`_dense_eager`: ``(lines [K, 4, M], valid
    [K, M], num_neighbors [B, N], num_lines [B, N])``."""
    dtype, device = positions.dtype, positions.device
    b, n, _ = positions.shape
    m = b * n
    if k > 0:
        px, py = positions.unbind(-1)
        idx, seen = _neighbors(px, py, active, k, range_sq)  # [K, M]
        seen = seen & active.reshape(m)
        num_neighbors = seen.sum(0).reshape(b, n)
        # What each neighbour slot gathers: position, velocity and radius of the other.
        state = torch.stack((px, py, velocities[..., 0], velocities[..., 1], radii), 0)
        state = state.reshape(5, m)
        idx = idx + torch.arange(0, m, n, device=device).repeat_interleave(n)  # rows in env
        # Small batches: every slot in one call (the op count, not the cache, is the cost
        # there); large ones slot by slot, whose ~50 temporaries of [M] stay in cache. The
        # lines are elementwise, so both give the same bits.
        per_call = k if k * m <= _ALL_SLOTS_AT_ONCE else 1
        like = dict(dtype=dtype, device=device)
        lines = torch.empty((k, 4, m), **like)
        defined = torch.empty((k, m), dtype=torch.bool, device=device)
        for first in range(0, k, per_call):
            slots = slice(first, first + per_call)
            ox, oy, ovx, ovy, o_r = state.index_select(1, idx[slots].reshape(-1))  # [C * M]
            sx, sy, svx, svy, sr = state if per_call == 1 else state.repeat(1, per_call)
            rx = ox - sx
            ry = oy - sy
            # One slot writes its rows of lines in place; all slots write [4, K * M] first.
            part = lines[first] if per_call == 1 else torch.empty((4, k * m), **like)
            # |rx, ry|^2 is the sort key's bits for real neighbours (finite anywhere else).
            defined[slots] = _orca_line(
                rx, ry, rx * rx + ry * ry, svx - ovx, svy - ovy, svx, svy, sr + o_r,
                inv_th, inv_ts, out=part,
            ).view(per_call, m)  # fmt: skip
            if per_call > 1:
                lines[:] = part.view(4, k, m).transpose(0, 1)
        valid = seen & defined
        num_lines = valid.sum(0).reshape(b, n)
    else:
        lines = torch.zeros((0, 4, m), dtype=dtype, device=device)
        valid = torch.zeros((0, m), dtype=torch.bool, device=device)
        num_neighbors = num_lines = torch.zeros((b, n), dtype=torch.long, device=device)
    return lines, valid, num_neighbors, num_lines


# --------------------------------------------------------------------------------------
# row-wise formulation (the torch.compile path)
# --------------------------------------------------------------------------------------
#
# The same algorithm written as straight-line elementwise code per row: every loop over
# neighbour slots is unrolled in Python and every branch becomes a select, so inductor can
# fuse a whole linear program into one vectorised loop over rows that keeps everything in
# registers. Eagerly it would be slow (thousands of small ops); it runs eagerly only in
# tests, to check it against RVO2 without paying for compilation.


def _sort_network(key: list[Tensor], payload: list[list[Tensor]]) -> None:
    """Stable ascending sort of ``key`` across the list, permuting each payload list alike.

    Odd-even transposition: adjacent compare-exchanges that swap on strict ``<`` only,
    hence stable. ``N`` rounds of ``N / 2`` exchanges, for the small ``N`` it is used for.
    """
    n = len(key)
    for r in range(n):
        for a in range(r % 2, n - 1, 2):
            swap = key[a + 1] < key[a]
            for lst in (key, *payload):
                lst[a], lst[a + 1] = (
                    torch.where(swap, lst[a + 1], lst[a]),
                    torch.where(swap, lst[a], lst[a + 1]),
                )


def _lp1_rowwise(k, dx, dy, px, py, ok_line, radius_sq, optx, opty, direction: bool):
    """Row-wise ``linearProgram1`` on line ``k`` of the line lists (``[R]`` tensors each)."""
    dkx, dky, pkx, pky = dx[k], dy[k], px[k], py[k]
    dot = pkx * dkx + pky * dky
    disc = (dot * dot + radius_sq) - (pkx * pkx + pky * pky)
    ok = disc >= 0.0
    sq = _sqrt(disc.clamp(min=0.0))
    t_left = -dot - sq
    t_right = -dot + sq
    for j in range(k):
        denom = dkx * dy[j] - dky * dx[j]
        numer = dx[j] * (pky - py[j]) - dy[j] * (pkx - px[j])
        parallel = denom.abs() <= RVO_EPSILON
        ok = ok & ~(ok_line[j] & parallel & (numer < 0.0))
        t = numer / torch.where(parallel, 1.0, denom)
        bounding = ok_line[j] & ~parallel
        t_right = torch.where(bounding & (denom >= 0.0), torch.minimum(t_right, t), t_right)
        t_left = torch.where(bounding & (denom < 0.0), torch.maximum(t_left, t), t_left)
    ok = ok & (t_left <= t_right)
    if direction:
        t = torch.where(optx * dkx + opty * dky > 0.0, t_right, t_left)
    else:
        t = dkx * (optx - pkx) + dky * (opty - pky)
        t = torch.minimum(torch.maximum(t, t_left), t_right)
    return ok, pkx + t * dkx, pky + t * dky


def _lp2_rowwise(dx, dy, px, py, ok_line, radius, optx, opty):
    """Row-wise ``linearProgram2`` (closest point); returns ``(x, y, line_fail)``."""
    k_slots = len(dx)
    radius_sq = radius * radius
    opt_sq = optx * optx + opty * opty
    outside = opt_sq > radius_sq
    inv = 1.0 / torch.where(outside, _sqrt(opt_sq), 1.0)
    res_x = torch.where(outside, (optx * inv) * radius, optx)
    res_y = torch.where(outside, (opty * inv) * radius, opty)
    alive = torch.ones_like(outside)
    line_fail = torch.full_like(radius, k_slots, dtype=torch.long)
    for k in range(k_slots):
        det = dx[k] * (py[k] - res_y) - dy[k] * (px[k] - res_x)
        viol = ok_line[k] & alive & (det > 0.0)
        ok, nx, ny = _lp1_rowwise(k, dx, dy, px, py, ok_line, radius_sq, optx, opty, False)
        take = viol & ok
        res_x = torch.where(take, nx, res_x)
        res_y = torch.where(take, ny, res_y)
        fail = viol & ~ok
        line_fail = torch.where(fail, k, line_fail)
        alive = alive & ~fail
    return res_x, res_y, line_fail


def _lp3_rowwise(lines: Tensor, valid: Tensor, begin: Tensor, radius: Tensor, res: Tensor):
    """Row-wise ``linearProgram3``; arguments and result as :func:`_lp3`."""
    dx, dy, px, py = (list(c.unbind(0)) for c in lines.unbind(1))
    ok_line = list(valid.unbind(0))
    k_slots = len(dx)
    radius_sq = radius * radius
    res_x, res_y = res.unbind(0)
    distance = torch.zeros_like(res_x)
    for i in range(k_slots):
        # Lines j < i projected onto line i (same-direction parallels dropped).
        qdx, qdy, qpx, qpy, q_ok = [], [], [], [], []
        for j in range(i):
            determinant = dx[i] * dy[j] - dy[i] * dx[j]
            parallel = determinant.abs() <= RVO_EPSILON
            same = parallel & ((dx[i] * dx[j] + dy[i] * dy[j]) > 0.0)
            s = (dx[j] * (py[i] - py[j]) - dy[j] * (px[i] - px[j])) / torch.where(
                parallel, 1.0, determinant
            )
            ex = dx[j] - dx[i]
            ey = dy[j] - dy[i]
            e_len_sq = ex * ex + ey * ey
            keep = ok_line[j] & ~same & (e_len_sq > 0.0)
            inv_e = 1.0 / _sqrt(torch.where(keep, e_len_sq, 1.0))
            qdx.append(ex * inv_e)
            qdy.append(ey * inv_e)
            qpx.append(torch.where(parallel, 0.5 * (px[i] + px[j]), px[i] + s * dx[i]))
            qpy.append(torch.where(parallel, 0.5 * (py[i] + py[j]), py[i] + s * dy[i]))
            q_ok.append(keep)
        # linearProgram2 in direction mode along the left normal of line i.
        optx, opty = -dy[i], dx[i]
        cand_x, cand_y = optx * radius, opty * radius
        failed = torch.zeros_like(ok_line[i])
        for k in range(i):
            det = qdx[k] * (qpy[k] - cand_y) - qdy[k] * (qpx[k] - cand_x)
            viol = q_ok[k] & ~failed & (det > 0.0)
            ok, nx, ny = _lp1_rowwise(k, qdx, qdy, qpx, qpy, q_ok, radius_sq, optx, opty, True)
            take = viol & ok
            cand_x = torch.where(take, nx, cand_x)
            cand_y = torch.where(take, ny, cand_y)
            failed = failed | (viol & ~ok)
        det = dx[i] * (py[i] - res_y) - dy[i] * (px[i] - res_x)
        act = ok_line[i] & (begin <= i) & (det > distance)
        take = act & ~failed
        res_x = torch.where(take, cand_x, res_x)
        res_y = torch.where(take, cand_y, res_y)
        distance = torch.where(act, dx[i] * (py[i] - res_y) - dy[i] * (px[i] - res_x), distance)
    return torch.stack((res_x, res_y))


def _dense_rowwise(
    agents: Tensor, active: Tensor, k: int, range_sq: float, inv_th: float, inv_ts: float
):
    """Neighbours, ORCA lines and ``linearProgram2`` for all rows, row-wise.

    Self-major layout, so that every load is contiguous along the batch and vectorises:
    row ``i * B + b`` is agent ``i`` of environment ``b``.

    Args:
        agents: ``[8, N, B]`` position x, y, velocity x, y, radius, max speed, preferred
            velocity x, y.
        active: ``[N, B]`` bool.
        k, range_sq, inv_th, inv_ts: as in :func:`_dense_eager`.

    Returns:
        ``(lines [K, 4, N * B], valid [K, N * B], res [2, N * B], line_fail [N * B],
        num_neighbors [N, B], num_lines [N, B])``.
    """
    px, py, vx, vy, radius, max_speed, optx, opty = agents.unbind(0)
    n = px.shape[0]
    not_self = torch.arange(n, device=px.device)[:, None]
    # Every other agent j as a candidate, carrying what its line needs through the sort
    # (cheaper than gathering by index afterwards: indirect loads do not vectorise).
    keys, rxs, rys, ovxs, ovys, ors = [], [], [], [], [], []
    for j in range(n):
        rx = px[j] - px  # other - self
        ry = py[j] - py
        dsq = rx * rx + ry * ry  # RVO2's absSq(position_ - other): the same bits
        seen = active[j] & (not_self != j) & (dsq < range_sq)
        keys.append(torch.where(seen, dsq, _INF))
        rxs.append(rx)
        rys.append(ry)
        ovxs.append(vx[j].expand_as(px))
        ovys.append(vy[j].expand_as(px))
        ors.append(radius[j].expand_as(px))
    # RVO2 keeps the K nearest, ties in visiting order (by index for N <= 10).
    _sort_network(keys, [rxs, rys, ovxs, ovys, ors])

    dx, dy, qx, qy, ok_line = [], [], [], [], []
    num_neighbors = torch.zeros_like(px, dtype=torch.long)
    for slot in range(k):
        seen = (keys[slot] < _INF) & active
        num_neighbors = num_neighbors + seen.long()
        ldx, ldy, lqx, lqy, defined = _orca_line(
            rxs[slot], rys[slot], keys[slot].clamp(max=range_sq), vx - ovxs[slot],
            vy - ovys[slot], vx, vy, radius + ors[slot], inv_th, inv_ts,
        )  # fmt: skip
        dx.append(ldx)
        dy.append(ldy)
        qx.append(lqx)
        qy.append(lqy)
        ok_line.append(seen & defined)

    # Everything stays [N, B] (no reshapes) so that inductor fuses it all into one loop.
    res_x, res_y, line_fail = _lp2_rowwise(dx, dy, qx, qy, ok_line, max_speed, optx, opty)
    m = px.numel()
    if k > 0:
        lines = torch.stack([torch.stack(c) for c in (dx, dy, qx, qy)], dim=1).reshape(k, 4, m)
        valid = torch.stack(ok_line)
        num_lines = valid.sum(0)
        valid = valid.reshape(k, m)
    else:
        lines = px.new_zeros((0, 4, m))
        valid = torch.zeros((0, m), dtype=torch.bool, device=px.device)
        num_lines = num_neighbors
    res = torch.stack((res_x, res_y)).reshape(2, m)
    return lines, valid, res, line_fail.reshape(m), num_neighbors, num_lines


# --------------------------------------------------------------------------------------
# with static obstacles (eager): RVO2's obstacle lines from casn_marl.orca_obstacles
# --------------------------------------------------------------------------------------


def check_obstacles(obstacles, positions: Tensor):
    """``obstacles`` as an :class:`~casn_marl.orca_obstacles.ObstacleSet` for
    ``positions`` ``[B, N, 2]``, or a ValueError naming what is wrong."""
    from .orca_obstacles import ObstacleSet

    if not isinstance(obstacles, ObstacleSet):
        raise ValueError(
            f"obstacles: expected an ObstacleSet (build_obstacles), got {type(obstacles).__name__}"
        )
    b = positions.shape[0]
    if obstacles.batch_size not in (1, b):
        raise ValueError(f"obstacles: expected a batch of 1 or {b}, got {obstacles.batch_size}")
    if obstacles.point.dtype != positions.dtype:
        raise ValueError(
            f"obstacles: expected dtype {positions.dtype} (that of positions), "
            f"got {obstacles.point.dtype}"
        )
    if obstacles.point.device != positions.device:
        raise ValueError(
            f"obstacles: expected device {positions.device} (that of positions), "
            f"got {obstacles.point.device}"
        )
    return obstacles.expand(b)


KERNELS = ("torch", "numba")
"""What may solve the ORCA with obstacles (``kernel=`` of :func:`orca_velocities`)."""


def check_kernel(kernel, device, dtype=torch.float32) -> str:
    """``kernel`` if it can run on ``device`` in ``dtype``, else a ValueError naming it."""
    if kernel not in KERNELS:
        raise ValueError(f"kernel: expected one of {KERNELS}, got {kernel!r}")
    if kernel == "numba":
        from .orca_numba import available

        if not available():
            raise ValueError('kernel: "numba" needs numba installed (pip install numba)')
        if torch.device(device).type != "cpu":
            raise ValueError(f'kernel: "numba" runs on the CPU, got device {device}')
        if dtype != torch.float32:
            # torch's float64 sqrt is not correctly rounded (its float32 one is, via
            # _sqrt), so a compiled loop could not give the torch bits.
            raise ValueError(f'kernel: "numba" computes in float32, got {dtype}')
    return kernel


def _pad_agents(obstacle_out, b: int, s: int, n: int) -> tuple:
    """:func:`~casn_marl.orca_obstacles.obstacle_lines`' ``(lines [K, 4, B * s], pushed
    [K, B * s], neighbours [B, s])`` of the first ``s`` agents as those of all ``n``: the
    others have none."""
    lines, pushed, count = obstacle_out
    k = lines.shape[0]
    all_lines = lines.new_zeros((k, 4, b, n))
    all_lines[..., :s] = lines.reshape(k, 4, b, s)
    all_pushed = pushed.new_zeros((k, b, n))
    all_pushed[..., :s] = pushed.reshape(k, b, s)
    all_count = count.new_zeros((b, n))
    all_count[:, :s] = count
    return all_lines.reshape(k, 4, b * n), all_pushed.reshape(k, b * n), all_count


def orca_with_obstacles(
    obstacles,
    positions, velocities, pref_velocities, radii, max_speeds, active,
    time_step: float, neighbor_dist: float, max_neighbors: int, time_horizon: float,
    time_horizon_obst: float, solve: int | None = None, kernel: str = "torch",
    info: bool = True,
):  # fmt: skip
    """:func:`casn_marl.orca.orca_velocities` with obstacles, on validated inputs.

    Obstacle lines first, then the agent lines (computed as without obstacles), then
    ``linearProgram2`` over all of them and, where it fails, ``linearProgram3`` with the
    obstacle lines hard. Past the first ``solve`` agents (None: none) rows are seen only:
    no obstacle lines, no program, velocity 0 (each row's answer is its own: the others
    keep their bits). ``kernel="numba"`` solves row by row (:mod:`casn_marl.orca_numba`);
    there ``info=False`` skips the seen-only rows, whose neighbour counts then stay 0.

    Returns:
        ``(velocities [B, N, 2], num_obstacle_neighbors [B, N], needed_lp3 [B, N],
        num_agent_neighbors [B, N], num_agent_lines [B, N])``.
    """
    if kernel == "numba":
        from .orca_numba import orca_with_obstacles as rows

        return rows(
            obstacles, positions, velocities, pref_velocities, radii, max_speeds, active,
            time_step, neighbor_dist, max_neighbors, time_horizon, time_horizon_obst, solve,
            info,
        )  # fmt: skip
    from .orca_obstacles import obstacle_lines

    dtype = positions.dtype
    b, n, _ = positions.shape
    m = b * n
    k = min(max_neighbors, n - 1) if n > 0 else 0
    one = torch.tensor(1.0, dtype=dtype)
    inv_th = float(one / _in_dtype(time_horizon, dtype))
    inv_ts = float(one / _in_dtype(time_step, dtype))
    nd = torch.tensor(neighbor_dist, dtype=dtype)
    range_sq = float(nd * nd)
    wanted, s = active, n if solve is None else min(solve, n)
    if s < n:  # the seen-only agents get no obstacle lines: computed for the others only
        wanted = active & (torch.arange(n, device=active.device) < s)
    few = [t[:, :s].contiguous() for t in (positions, velocities, radii, max_speeds, active)]
    o_lines, o_valid, num_obst = obstacle_lines(
        obstacles, *few, time_horizon_obst=time_horizon_obst
    )
    if s < n:  # back to the rows of all n agents
        o_lines, o_valid, num_obst = _pad_agents((o_lines, o_valid, num_obst), b, s, n)
    a_lines, a_valid, num_neighbors, num_lines = _agent_lines_eager(
        positions, velocities, radii, active, k, range_sq, inv_th, inv_ts
    )
    lines = torch.cat((o_lines, a_lines)).contiguous()
    valid = torch.cat((o_valid, a_valid))
    radius = max_speeds.reshape(m)
    pref = pref_velocities.reshape(m, 2).t().contiguous()
    res, line_fail = _lp2_closest(lines, valid, radius, pref, wanted.reshape(m))
    needed = line_fail < lines.shape[0]
    rows = torch.nonzero(needed).squeeze(1)
    if rows.numel():
        res3 = _lp3(
            _take_rows(lines, rows), valid.index_select(1, rows),
            line_fail.index_select(0, rows), radius.index_select(0, rows),
            res.index_select(1, rows), o_lines.shape[0],
        )  # fmt: skip
        res = res.index_copy(1, rows, res3)
    out = torch.where(wanted[..., None], res.t().reshape(b, n, 2), 0.0)
    return out, num_obst, needed.reshape(b, n), num_neighbors, num_lines
