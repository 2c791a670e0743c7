"""Static obstacles in the world: each env's layout, and the robot's geometry against it.

A world whose layouts (its config's, and any a curriculum stage may bring: the
``layouts=`` argument of :class:`~casn_marl.world.CrowdWorld`) have obstacles keeps a
:class:`WorldObstacles`: a table of those layouts, and for every env the rows of the
layout its last reset took (``cfg.layout`` of that reset's config):

* ``segments [B, S, 2, 2]`` + ``segment_mask [B, S]``: the polygons' edges, what the robot
  sees (:func:`obstacle_rows`, :func:`lidar`) and can hit (:func:`obstacle_separation`);
* ``orca [B, V, ...]``: the :class:`~casn_marl.orca_obstacles.ObstacleSet` that RVO2's
  obstacle model (the ORCA humans) reads, and ``polygons``, the vertex lists per env (the
  ``rvo2`` policy builds its simulators from them).

``S`` and ``V`` are the most any layout of the table has. A world whose layouts have no
obstacles (``open``) keeps none of this: no obstacle tensor exists and no obstacle code
runs, so the open world keeps its bits.

The geometry functions run on torch tensors or numpy arrays (:mod:`casn_marl.arrays`; the
host step of :mod:`casn_marl.world.host`) and broadcast over free leading dims (``[B]`` for
the world, ``[B, A]`` for the SARL lookahead's candidates against segments ``[B, 1]``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch

from ..arrays import namespace
from ..config import ROBOT_OBSTACLE_VIEWS, layout_spec
from ..orca import check_kernel
from ..orca_obstacles import ObstacleSet, build_obstacles
from . import obstacles_numba

__all__ = [
    "ROBOT_OBSTACLE_VIEWS",
    "Obstacles",
    "WorldObstacles",
    "layout_segments",
    "point_segment_distance",
    "obstacle_separation",
    "obstacle_rows",
    "lidar",
    "obstacle_parts",
    "observe_obstacles",
]


class Obstacles(NamedTuple):
    """The obstacle segments the rules read, leading dims ``[...]``.

    Attributes:
        segments: ``[..., S, 2, 2]`` each segment's two end points (m).
        mask: ``[..., S]`` bool, the segment exists (padding is False).
        kernel: ``"torch"`` (the rules as written) or ``"numba"``: :func:`obstacle_separation`
            and :func:`obstacle_rows` then run the compiled loops of
            :mod:`casn_marl.world.obstacles_numba` (the same bits) on the operands those
            take (one robot per env, float32 on the CPU), and the torch code on any other.
    """

    segments: torch.Tensor
    mask: torch.Tensor
    kernel: str = "torch"

    def unsqueeze(self, dim: int) -> Obstacles:
        """A new leading dim of size 1 at ``dim`` (as :meth:`WorldState.unsqueeze
        <casn_marl.world.state.WorldState.unsqueeze>`)."""
        return Obstacles(self.segments.unsqueeze(dim), self.mask.unsqueeze(dim), self.kernel)

    def rows(self, rows) -> Obstacles:
        """The rows ``rows [R]`` of the leading dim."""
        return Obstacles(self.segments[rows], self.mask[rows], self.kernel)


def _polygons(layout: str) -> tuple:
    """The polygons of a layout spec (``"open"`` has none)."""
    if layout == "open":
        return ()
    from ..layouts import load_layout

    return load_layout(layout).polygons


def layout_segments(polygons) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """The edges of ``polygons``: a ring's ``n`` edges for three or more vertices, the one
    segment of a two-vertex wall."""
    out = []
    for poly in polygons:
        pts = [tuple(map(float, p)) for p in poly]
        if len(pts) == 2:
            out.append((pts[0], pts[1]))
        else:
            out.extend((pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts)))
    return out


class WorldObstacles:
    """The obstacle table of a world's layouts and each env's rows of it.

    Args:
        layouts: the layout specs (names or paths) the world may see; the first is the
            world config's, which every env holds until its first reset.
        batch_size: B.
        dtype, device: of the float tensors.

    Attributes:
        names: the table's layout specs, in order; ``index [B]`` int64 each env's.
        segments, segment_mask: ``[B, S, 2, 2]``, ``[B, S]``.
        orca: the :class:`~casn_marl.orca_obstacles.ObstacleSet` ``[B, V, ...]``.
        polygons: ``B`` per-env polygon tuples (the layout's).
    """

    def __init__(self, layouts: Sequence[str], batch_size: int, dtype, device):
        self.dtype, self.device = dtype, device
        self.names: list[str] = []
        for name in layouts:
            if name not in self.names:
                self.names.append(name)
        self.index = torch.zeros(batch_size, dtype=torch.int64, device=device)
        self._build_table()
        self._gather_all()

    @staticmethod
    def any_obstacles(layouts: Sequence[str]) -> bool:
        """Whether any of ``layouts`` has obstacles."""
        return any(len(_polygons(name)) for name in layouts)

    def _build_table(self) -> None:
        """The per-layout tables, padded to the largest layout: ``[L, S, 2, 2]`` segments
        and the ``[L, V, ...]`` ObstacleSet."""
        self._polygons = [_polygons(name) for name in self.names]
        segs = [layout_segments(p) for p in self._polygons]
        s = max(len(x) for x in segs)
        f = dict(dtype=self.dtype, device=self.device)
        table = torch.zeros(len(segs), s, 2, 2, **f)
        mask = torch.zeros(len(segs), s, dtype=torch.bool, device=self.device)
        for i, x in enumerate(segs):
            if x:
                table[i, : len(x)] = torch.tensor(x, **f)
                mask[i, : len(x)] = True
        self._segments, self._mask = table, mask
        self._orca = build_obstacles(
            [list(p) for p in self._polygons], dtype=self.dtype, device=self.device,
            name="layouts",
        )  # fmt: skip

    def _gather_all(self) -> None:
        """Every env's rows from the table (after building or growing it)."""
        idx = self.index
        self.segments = self._segments[idx]
        self.segment_mask = self._mask[idx]
        self.orca = ObstacleSet(*(t[idx] for t in self._orca))
        self.polygons = [self._polygons[i] for i in idx.tolist()]

    def layout_index(self, layout: str) -> int:
        """The table row of ``layout``, added (and every table grown) if new."""
        if layout not in self.names:
            self.names.append(layout)
            self._build_table()
            self._gather_all()
        return self.names.index(layout)

    def write(self, env_ids: torch.Tensor, layout: str) -> None:
        """The envs ``env_ids [E]`` take ``layout``'s obstacles (written in place)."""
        i = self.layout_index(layout)
        self.index[env_ids] = i
        self.segments[env_ids] = self._segments[i]
        self.segment_mask[env_ids] = self._mask[i]
        for row, table in zip(self.orca, self._orca, strict=True):
            row[env_ids] = table[i]
        for e in env_ids.tolist():
            self.polygons[e] = self._polygons[i]

    def check_index(self, index) -> None:
        """Refuse table rows ``index`` that are not ``[B]`` int64 rows of this table."""
        ok = isinstance(index, torch.Tensor) and index.shape == self.index.shape
        ok = ok and not index.is_floating_point() and index.dtype != torch.bool
        if not ok or bool(((index < 0) | (index >= len(self.names))).any()):
            raise ValueError(
                f"state_dict: obstacle_layout must be [{self.index.shape[0]}] int64 indices "
                f"into this world's {len(self.names)} layouts"
            )

    def checked_index(self, index) -> torch.Tensor:
        """A ``state_dict``'s ``obstacle_layout`` checked (:meth:`check_index`); None (a
        checkpoint from before per-env obstacles) is the config's layout for every env."""
        if index is None:
            return torch.zeros_like(self.index)
        self.check_index(index)
        return index

    def crowd_fields(self) -> dict:
        """The :class:`~casn_marl.humans.CrowdState` fields of each env's obstacles. Where
        every env holds one layout, the set is that layout's row broadcast (the same
        values: RVO2's obstacle model then reads one set, not ``B`` copies)."""
        first = int(self.index[0])
        if bool((self.index == first).all()):
            return {
                "obstacles": self._row(first).expand(self.index.shape[0]),
                "polygons": self.polygons,
            }
        return {"obstacles": self.orca, "polygons": self.polygons}

    def load_index(self, index: torch.Tensor) -> None:
        """Restore every env's layout from table rows ``index [B]`` (a ``state_dict``)."""
        self.check_index(index)
        self.index = index.to(device=self.device, dtype=torch.int64).clone()
        self._gather_all()

    def view(self, kernel: str = "torch") -> Obstacles:
        """The :class:`Obstacles` the rules read, ``[B]``, computed on ``kernel``."""
        return Obstacles(self.segments, self.segment_mask, kernel)

    def _row(self, i: int) -> ObstacleSet:
        """Row ``i`` of the table as a batch-1 set."""
        return ObstacleSet(*(t[i : i + 1] for t in self._orca))

    def layout_set(self, layout: str) -> tuple[ObstacleSet, tuple]:
        """``(set, polygons)``: ``layout``'s row of the table as a batch-1
        :class:`~casn_marl.orca_obstacles.ObstacleSet` (what an env of that layout holds),
        and its polygons."""
        i = self.layout_index(layout)
        return self._row(i), self._polygons[i]

    def rows(self, rows: torch.Tensor) -> tuple[ObstacleSet, list]:
        """The ORCA set and polygons of the envs ``rows [E]`` (for a partial policy call)."""
        return ObstacleSet(*(t[rows] for t in self.orca)), [self.polygons[i] for i in rows.tolist()]


# --------------------------------------------------------------------------------------
# a world's obstacles (CrowdWorld's)
# --------------------------------------------------------------------------------------


def world_obstacles(config, layouts, batch_size: int, dtype, device):
    """The :class:`~casn_marl.world.obstacles.WorldObstacles` of a world whose layouts
    (``config.layout`` first, then ``layouts``) have obstacles, else None."""
    if isinstance(layouts, str | bytes) or not isinstance(layouts, Sequence):
        raise ValueError(f"layouts: expected a list of layout names or paths, got {layouts!r}")
    names = [config.layout]
    for i, spec in enumerate(layouts):
        try:
            names.append(layout_spec(f"layouts[{i}]", spec))
        except ValueError as exc:
            raise ValueError(f"layouts[{i}]: {exc}") from None
    if not WorldObstacles.any_obstacles(names):
        return None
    return WorldObstacles(names, batch_size, dtype, device)


def obstacles_for(world, config):
    """``world.obstacles``, created when a reset's ``config`` first brings obstacles."""
    if world.obstacles is None and config.layout != world.config.layout:
        b, dtype, device = world.batch_size, world.dtype, world.device
        return world_obstacles(world.config, [config.layout], b, dtype, device)
    return world.obstacles


def world_obstacle_kernel(world) -> str:
    """What computes a world's obstacle geometry (:class:`~casn_marl.world.obstacles.Obstacles`):
    ``"torch"`` (the default), or ``"numba"`` (the same bits; CPU and float32 only)."""
    return world.__dict__.get("_obstacle_kernel", "torch")


def set_world_obstacle_kernel(world, kernel: str) -> None:
    world._obstacle_kernel = check_kernel(kernel, world.device, world.dtype)


# --------------------------------------------------------------------------------------
# geometry (torch tensors or numpy arrays, free leading dims)
# --------------------------------------------------------------------------------------


def _cross(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _closest_on_segment(p, a, b):
    """The closest point of segments ``a -> b`` ``[..., 2]`` to points ``p``."""
    xp = namespace(p)
    d = b - a
    dd = (d * d).sum(-1)
    t = ((p - a) * d).sum(-1) / xp.clamp_min(dd, 1e-12)
    return a + xp.clip(t, 0.0, 1.0)[..., None] * d


def point_segment_distance(p, a, b):
    """``[...]`` distance from points ``p`` to segments ``a -> b`` (all ``[..., 2]``)."""
    return namespace(p).norm(p - _closest_on_segment(p, a, b))


def obstacle_separation(robot_position, robot_velocity, robot_radius, obstacles, dt: float):
    """The robot's closest approach to each obstacle segment along the step, minus its
    radius (negative: a collision), as :func:`~casn_marl.geometry.separation_along_step`
    for the workers: the robot moves from ``p`` to ``p + v dt`` with its command ``v``.

    Args:
        robot_position, robot_velocity: ``[..., 2]``; robot_radius: ``[...]``.
        obstacles: :class:`Obstacles` broadcasting against ``[...]``.
        dt: the step (s).

    Returns:
        ``[..., S]`` metres (inf for padding segments).
    """
    if obstacles.kernel == "numba" and obstacles_numba.fits(robot_position, obstacles):
        return obstacles_numba.obstacle_separation(
            robot_position, robot_velocity, robot_radius, obstacles, dt
        )
    xp = namespace(robot_position)
    p0 = robot_position[..., None, :]
    p1 = (robot_position + robot_velocity * dt)[..., None, :]
    a, b = obstacles.segments[..., 0, :], obstacles.segments[..., 1, :]
    path, edge = p1 - p0, b - a  # [..., 1, 2] and [..., S, 2]: every result is [..., S]
    # The path's two ends and the segment's two ends, [..., 2, 1, 2] and [..., 2, S, 2]:
    # each pair in one pass (the same per-element arithmetic as one at a time).
    ends = xp.cat(xp.broadcast(p0, p1), -2)[..., None, :]
    corners = obstacles.segments.swapaxes(-3, -2)
    # A proper crossing of the path and the segment (each one's ends on either side of the
    # other); touching is caught by the distances.
    side = _cross(path[..., None, :, :], corners - p0[..., None, :, :])  # [..., 2, S]
    turn = _cross(edge[..., None, :, :], ends - a[..., None, :, :])  # [..., 2, S]
    crossing = (side[..., 0, :] * side[..., 1, :] < 0) & (turn[..., 0, :] * turn[..., 1, :] < 0)
    # The path's ends to the segment, the segment's ends to the path: [..., 2, S] each.
    gap = xp.cat(
        [
            point_segment_distance(ends, a[..., None, :, :], b[..., None, :, :]),
            point_segment_distance(corners, p0[..., None, :, :], p1[..., None, :, :]),
        ],
        -2,
    )
    gap = xp.amin(gap, -2)
    gap = xp.where(crossing, 0.0, gap) - robot_radius[..., None]
    return xp.where(obstacles.mask, gap, float("inf"))


def obstacle_rows(robot_position, robot_radius, c, s, obstacles, k: int, type_columns: bool):
    """The ``k`` obstacle segments nearest the robot as rows of the workers' format
    (:func:`~casn_marl.world.rules.observe_robot`), nearest first.

    A row is the segment's closest point to the robot's centre in its goal frame (px, py),
    velocity 0 (vx, vy), radius 0, the distance to the robot's centre, the radius sum
    (the robot's radius), and with ``type_columns`` a zero type one-hot and zone 0.

    Args:
        robot_position: ``[..., 2]``; robot_radius: ``[...]``.
        c, s: ``[...]`` cosine and sine of the goal direction.
        obstacles: :class:`Obstacles` broadcasting against ``[...]``.
        k: rows; type_columns: whether the four type columns follow.

    Returns:
        ``(rows [..., k, 7 or 11], mask [..., k])``; rows past the valid segments are 0.
    """
    if obstacles.kernel == "numba" and obstacles_numba.fits(robot_position, obstacles):
        return obstacles_numba.obstacle_rows(
            robot_position, robot_radius, c, s, obstacles, k, type_columns
        )
    xp = namespace(robot_position)
    a, b = obstacles.segments[..., 0, :], obstacles.segments[..., 1, :]
    p = robot_position[..., None, :]
    rel = _closest_on_segment(p, a, b) - p  # [..., S, 2]
    distance = xp.norm(rel)
    mask = xp.expand(obstacles.mask, distance.shape)
    order = xp.argsort(xp.where(mask, distance, float("inf")), -1)[..., :k]
    rel = xp.take_along(rel, order[..., None], -2)
    distance, mask = xp.take_along(distance, order, -1), xp.take_along(mask, order, -1)
    cc, ss = c[..., None], s[..., None]
    x, y = rel[..., 0], rel[..., 1]
    zero = xp.zeros_like(distance)
    radius_sum = xp.expand(robot_radius[..., None], distance.shape)
    columns = [x * cc + y * ss, y * cc - x * ss, zero, zero, zero, distance, radius_sum]
    if type_columns:
        columns += [zero] * 4
    rows = xp.stack(columns, -1)
    rows = xp.where(mask[..., None], rows, 0.0)
    pad = k - rows.shape[-2]
    if pad > 0:  # fewer segments than rows
        lead = rows.shape[:-2]
        rows = xp.cat([rows, xp.zeros((*lead, pad, rows.shape[-1]), rows)], -2)
        mask = xp.cat([mask, xp.zeros((*lead, pad), mask)], -1)
    return rows, mask


def lidar(robot_position, rot, obstacles, beams: int, max_range: float):
    """Free range along ``beams`` rays from the robot's centre to the first obstacle
    segment, capped at ``max_range``.

    Beam ``j`` points at ``rot + 2 pi j / beams`` (world frame): beam 0 along the goal
    direction, counter-clockwise (the robot's goal frame).

    Args:
        robot_position: ``[..., 2]``; rot: ``[...]`` the goal direction (radians).
        obstacles: :class:`Obstacles` broadcasting against ``[...]``.

    Returns:
        ``[..., beams]`` metres.
    """
    xp = namespace(rot)
    angles = rot[..., None] + (2 * math.pi / beams) * xp.arange(beams, rot)
    u = xp.stack([xp.cos(angles), xp.sin(angles)], -1)[..., :, None, :]  # [..., L, 1, 2]
    a = obstacles.segments[..., None, :, 0, :]  # [..., 1, S, 2]
    e = obstacles.segments[..., None, :, 1, :] - a
    w = a - robot_position[..., None, None, :]
    denom = _cross(u, e)
    safe = xp.where(denom == 0, 1.0, denom)
    t = _cross(w, e) / safe  # along the ray
    f = _cross(w, u) / safe  # along the segment
    hit = (denom != 0) & (t >= 0) & (f >= 0) & (f <= 1) & obstacles.mask[..., None, :]
    t = xp.amin(xp.where(hit, t, float("inf")), -1)
    return xp.clip(t, None, max_range)


def obstacle_parts(config, row_dim: int) -> dict[str, tuple[int, ...]]:
    """The robot's obstacle observation parts in a world with obstacles, name ->
    unbatched shape: ``obstacles [K, row_dim]`` + ``obstacle_mask [K]`` (``"segments"``,
    ``"both"``), ``lidar [L]`` (``"lidar"``, ``"both"``)."""
    view = config.robot_obstacle_view
    parts: dict[str, tuple[int, ...]] = {}
    if view in ("segments", "both"):
        parts["obstacles"] = (config.obstacle_rows, row_dim)
        parts["obstacle_mask"] = (config.obstacle_rows,)
    if view in ("lidar", "both"):
        parts["lidar"] = (config.lidar_beams,)
    return parts


def observe_obstacles(state, rot, c, s, config, row_dim: int) -> dict:
    """The robot's obstacle parts of :func:`~casn_marl.world.rules.observe_robot`:
    ``obstacles [..., K, row_dim]`` + ``obstacle_mask [..., K]`` and/or ``lidar [..., L]``,
    as ``config.robot_obstacle_view`` says (:func:`obstacle_parts`), from ``state``'s
    obstacles and the goal direction ``rot`` (its cosine ``c`` and sine ``s``) ``[...]``."""
    parts = obstacle_parts(config, row_dim)
    out = {}
    if "obstacles" in parts:
        out["obstacles"], out["obstacle_mask"] = obstacle_rows(
            state.robot_position, state.robot_radius, c, s, state.obstacles,
            config.obstacle_rows, config.observe_worker_type,
        )  # fmt: skip
    if "lidar" in parts:
        out["lidar"] = lidar(
            state.robot_position, rot, state.obstacles, config.lidar_beams, config.lidar_range
        )
    return out
