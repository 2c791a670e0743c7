"""An upper bound on a robot's success in a layout: is there any path at all?

The workers ignore the robot (``humans_see_robot=False``, the paper's setting), so their
paths do not depend on what the robot does. This script records them for each test case
(the robot parked far away), then searches every robot path at once on a grid: from the
robot's start, at most ``v_pref * time_step`` per step in any direction, keeping its disc
clear of every worker, vehicle and wall at each step (``--zones``: of every worker's and
vehicle's zone too), until it is within its radius of the goal before the timeout. The fraction of cases
with such a path bounds what any robot policy can reach there:

    python benchmarks/path_bound.py --layout corridor --n-humans 10 --cases 100
    python benchmarks/path_bound.py --layout corridor --zones --box -2.2 -5.5 2.2 5.5

``--box x0 y0 x1 y1`` keeps the robot inside a rectangle (the world itself does not: a
robot may walk round a corridor's wall ends). Clearances are checked at the steps'
instants on a ``--grid`` m grid, so the bound is a little loose, never tight.
"""

from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F

from casn_marl.config import CrowdConfig
from casn_marl.layouts import load_layout
from casn_marl.seeds import case_seeds
from casn_marl.world import CrowdWorld
from casn_marl.world.obstacles import layout_segments, point_segment_distance

#: Where the robot is parked while the workers' paths are recorded.
_FAR = 1000.0


def record_paths(cfg: CrowdConfig, cases: int, first_seed: int):
    """Every worker's and vehicle's position at each step of ``cases`` test cases.

    Returns:
        ``(start [E, 2], goal [E, 2], workers [T + 1, E, N, 2], radius [E, N],
        active [E, N], zone [E, N], vehicles [T + 1, E, Q, 2], vehicle_radius [E, Q])``.
    """
    world = CrowdWorld(cfg, cases)
    world.reset(case_seeds(first_seed, 0, cases, "cpu"))
    start, goal = world.robot_position.clone(), world.robot_goal.clone()
    state = world.state()
    radius, active = state.radius.clone(), state.active.clone()
    zone = world.zones[state.worker_type]
    stop = torch.zeros(cases, dtype=torch.int64)
    workers, vehicles = [], []
    for t in range(cfg.max_steps):
        workers.append(world.position.clone())
        vehicles.append(world.state().equipment_position.clone())
        if t == cfg.max_steps - 1:
            break
        # Parked far from everything, with a goal farther still: nothing ends the episode.
        world.robot_position = torch.full_like(start, _FAR)
        world.robot_goal = torch.full_like(goal, 2 * _FAR)
        world.done = torch.zeros_like(world.done)
        world.step(stop)
    state = world.state()
    vehicle_radius = torch.where(state.equipment_active, state.equipment_radius, 0.0)
    return (
        start, goal, torch.stack(workers), radius, active, zone, torch.stack(vehicles),
        vehicle_radius,
    )  # fmt: skip


def path_exists(layout: str, n_humans: int, cases: int, first_seed=1000, grid=0.125,
                zones=False, box=None) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """``(found [E] bool, arrival [E] s, NaN where none)`` of each test case."""
    cfg = CrowdConfig(layout=layout, n_humans=n_humans, max_humans=max(n_humans, 1))
    start, goal, workers, radius, active, zone, vehicles, v_radius = record_paths(
        cfg, cases, first_seed
    )
    lay = load_layout(layout)
    x0, y0, x1, y1 = lay.bounds
    xs, ys = torch.arange(x0 + grid / 2, x1, grid), torch.arange(y0 + grid / 2, y1, grid)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    cells = torch.stack([gx, gy], -1).reshape(-1, 2)  # [C, 2]
    r = cfg.robot_radius
    clear = torch.ones(len(cells), dtype=torch.bool)
    segments = torch.tensor(layout_segments(lay.polygons), dtype=cells.dtype).reshape(-1, 2, 2)
    if len(segments):
        gap = point_segment_distance(cells[:, None], segments[None, :, 0], segments[None, :, 1])
        clear &= gap.amin(1) >= r
    if box is not None:
        bx0, by0, bx1, by1 = box
        clear &= (cells[:, 0] >= bx0) & (cells[:, 0] <= bx1)
        clear &= (cells[:, 1] >= by0) & (cells[:, 1] <= by1)
    reach = torch.zeros(cases, len(cells), dtype=torch.bool)
    reach[torch.arange(cases), torch.cdist(start, cells).argmin(1)] = True
    at_goal = torch.cdist(goal, cells) < r  # [E, C]
    k = round(cfg.robot_v_pref * cfg.time_step / grid)  # cells per step
    offsets = torch.arange(-k, k + 1, dtype=cells.dtype)
    kernel = ((offsets[:, None] ** 2 + offsets[None] ** 2) <= k * k).to(cells.dtype)
    kernel = kernel[None, None]
    keep = radius + r + (zone if zones else 0.0)  # [E, N] centre distance to keep
    found = torch.zeros(cases, dtype=torch.bool)
    arrival = torch.full((cases,), float("nan"))
    for t in range(1, len(workers)):
        near = torch.cdist(cells.expand(cases, -1, -1), workers[t]) < keep[:, None]
        free = clear & ~(near & active[:, None]).any(-1)
        if vehicles.shape[2]:
            v_keep = v_radius + r + (cfg.equipment_zone if zones else 0.0)  # [E, Q]
            hit = torch.cdist(cells.expand(cases, -1, -1), vehicles[t]) < v_keep[:, None]
            free &= ~(hit & (v_radius > 0)[:, None]).any(-1)
        grown = F.conv2d(reach.to(cells.dtype).view(cases, 1, len(ys), len(xs)), kernel, padding=k)
        reach = (grown.view(cases, -1) > 0) & free
        new = (reach & at_goal).any(1) & ~found
        arrival[new] = t * cfg.time_step
        found |= new
    return found, arrival


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--layout", default="corridor")
    parser.add_argument("--n-humans", type=int, default=10)
    parser.add_argument("--cases", type=int, default=100)
    parser.add_argument("--first-seed", type=int, default=1000)
    parser.add_argument("--grid", type=float, default=0.125)
    parser.add_argument("--zones", action="store_true", help="keep out of the zones too")
    parser.add_argument("--box", type=float, nargs=4, default=None)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    t0 = time.process_time()
    found, arrival = path_exists(
        args.layout, args.n_humans, args.cases, args.first_seed, args.grid, args.zones, args.box
    )
    mean = float(arrival[found].mean()) if bool(found.any()) else float("nan")
    late = float(arrival[found].quantile(0.95)) if bool(found.any()) else float("nan")
    print(
        f"{args.layout}, {args.n_humans} workers, {args.cases} cases from seed "
        f"{args.first_seed}{', zones kept' if args.zones else ''}: a path in "
        f"{float(found.float().mean()):.3f} of them, arriving at {mean:.2f} s on average "
        f"(95th percentile {late:.2f} s; {time.process_time() - t0:.0f} s CPU)"
    )


if __name__ == "__main__":
    main()
