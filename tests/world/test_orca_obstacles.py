"""casn_marl.orca with static polygon obstacles against RVO2 itself (pyrvo)."""

from __future__ import annotations

import math

import pytest
import torch

from casn_marl.orca import orca_velocities
from casn_marl.orca_obstacles import ObstacleSet, _neighbors, build_obstacles, obstacle_lines

pyrvo = pytest.importorskip("pyrvo")

TIME_STEP = 0.25
TH_OBST = 5.0


# --------------------------------------------------------------------------------------
# layouts and RVO2 references
# --------------------------------------------------------------------------------------


def rect(x0, y0, x1, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]  # counter-clockwise


def random_layout(g: torch.Generator, kind: int):
    """Polygons in an 8 m square: columns, walls, L-shaped (non-convex) blocks, a
    triangle and free segments, placed at random so that their lines cut each other
    (RVO2 then splits edges)."""
    u = lambda *s: torch.rand(*s, generator=g).tolist()  # noqa: E731
    polys = []
    for cx, cy in zip(u(3 + kind), u(3 + kind)):  # columns, 0.3-0.6 m
        w, h = (0.3 + 0.3 * v for v in u(2))
        x, y = -4 + 8 * cx, -4 + 8 * cy
        polys.append(rect(x, y, x + w, y + h))
    x, y = (-3 + 6 * v for v in u(2))  # an L: concave at (x + 1, y + 0.4)
    polys.append(
        [(x, y), (x + 2, y), (x + 2, y + 0.4), (x + 1, y + 0.4), (x + 1, y + 1.5), (x, y + 1.5)]
    )
    x, y, a = -3 + 6 * u(1)[0], -3 + 6 * u(1)[0], 2 * math.pi * u(1)[0]
    polys.append([(x, y), (x + 3 * math.cos(a), y + 3 * math.sin(a))])  # a wall segment
    x, y = (-3 + 6 * v for v in u(2))
    polys.append([(x, y), (x + 1.2, y + 0.3), (x + 0.4, y + 1.1)])  # a triangle
    if kind % 2:  # a long thin wall (a 4-gon) across the square
        polys.append(rect(-3.5, 0.05, 3.5, 0.25))
    return polys


def rvo2_sim(polys, time_step=TIME_STEP):
    sim = pyrvo.RVOSimulator(time_step, 10.0, 10, 5.0, TH_OBST, 0.3, 1.0)
    for p in polys:
        sim.add_obstacle(p)
    sim.process_obstacles()
    return sim


def inside_any(obst: ObstacleSet, b: int, pts: torch.Tensor, margin: torch.Tensor):
    """``[P]`` bool: a disc of radius ``margin`` at ``pts`` ``[P, 2]`` touches an obstacle
    of env ``b`` (an edge closer than the margin, or the centre inside a closed ring)."""
    v = obst.valid[b]
    p1 = obst.point[b][v].double()
    p2 = obst.point[b][obst.next[b][v]].double()
    x = pts.double()[:, None]
    d = p2 - p1
    t = (((x - p1) * d).sum(-1) / (d * d).sum(-1)).clamp(0, 1)
    near = ((x - (p1 + t[..., None] * d)).norm(dim=-1) < margin[:, None].double()).any(-1)
    # Even-odd crossing count (a 2-vertex ring's two edges cancel out).
    y0, y1 = p1[:, 1], p2[:, 1]
    cross = ((y0 > x[..., 1]) != (y1 > x[..., 1])) & (
        x[..., 0] < p1[:, 0] + (x[..., 1] - y0) * d[:, 0] / torch.where(d[:, 1] == 0, 1.0, d[:, 1])
    )
    return near | (cross.sum(-1) % 2 == 1)


def segment_distances(obst, edges, p):
    """Distances (float64) from ``p`` to the listed edges of a batch-1 set."""
    out = []
    for e in edges:
        a, c = obst.point[0, e].double(), obst.point[0, obst.next[0, e]].double()
        t = float(((p.double() - a) @ (c - a)) / ((c - a) @ (c - a)))
        out.append(float((p.double() - (a + min(max(t, 0.0), 1.0) * (c - a))).norm()))
    return out


def place_agents(g, obst, b, n, polys):
    """``n`` agents of env ``b`` clear of the obstacles and of each other: half of them
    close to a random polygon vertex (corners are where RVO2's cases meet)."""
    radii = 0.3 + 0.1 * torch.rand(n, generator=g)
    pos = torch.empty(n, 2)
    verts = torch.tensor([v for p in polys for v in p])
    for i in range(n):
        for _ in range(2000):
            if i % 2 == 0:
                c = verts[torch.randint(len(verts), (1,), generator=g)][0]
                a = 2 * math.pi * float(torch.rand(1, generator=g))
                d = float(radii[i]) * (1.05 + 1.5 * float(torch.rand(1, generator=g)))
                p = c + d * torch.tensor([math.cos(a), math.sin(a)])
            else:
                p = torch.rand(2, generator=g) * 8 - 4
            if inside_any(obst, b, p[None], radii[i : i + 1])[0]:
                continue
            if i and ((pos[:i] - p).norm(dim=-1) <= radii[:i] + radii[i]).any():
                continue
            pos[i] = p
            break
        else:
            raise RuntimeError("no room")
    return pos, radii


def record_rvo2(polys, pos, radii, goals, speeds, steps):
    """Run RVO2 for ``steps`` steps towards ``goals`` and record every state it solved:
    ``(positions, velocities, prefs [T, N, 2], new velocities [T, N, 2], obstacle
    neighbour ids [T][N] lists)``, float32."""
    sim = rvo2_sim(polys)
    n = pos.shape[0]
    for i in range(n):
        sim.add_agent(pos[i].tolist(), 10.0, 10, 5.0, TH_OBST, float(radii[i]), float(speeds[i]))
    rec = {"pos": [], "vel": [], "pref": [], "new": [], "nbrs": []}
    for _ in range(steps):
        p = torch.tensor([sim.get_agent_position(i).to_tuple() for i in range(n)])
        v = torch.tensor([sim.get_agent_velocity(i).to_tuple() for i in range(n)])
        to_goal = goals - p
        dist = to_goal.norm(dim=-1, keepdim=True)
        pref = torch.where(dist > speeds[:, None], to_goal / dist * speeds[:, None], to_goal)
        for i in range(n):
            sim.set_agent_pref_velocity(i, pref[i].tolist())
        pref = torch.tensor([sim.get_agent_pref_velocity(i).to_tuple() for i in range(n)])
        sim.do_step()
        rec["pos"].append(p)
        rec["vel"].append(v)
        rec["pref"].append(pref)
        rec["new"].append(torch.tensor([sim.get_agent_velocity(i).to_tuple() for i in range(n)]))
        rec["nbrs"].append(
            [
                [
                    sim.get_agent_obstacle_neighbor(i, k)
                    for k in range(sim.get_agent_num_obstacle_neighbors(i))
                ]
                for i in range(n)
            ]
        )
    return {k: torch.stack(v) if k != "nbrs" else v for k, v in rec.items()}


def recorded_states(n_layouts, n_agents, steps, seed):
    """Recorded RVO2 states over ``n_layouts`` random layouts: one batch row per (layout,
    step), each with its own layout's obstacle set (padded to the largest)."""
    g = torch.Generator().manual_seed(seed)
    layouts = [random_layout(g, k) for k in range(n_layouts)]
    rows = {
        "pos": [],
        "vel": [],
        "pref": [],
        "new": [],
        "nbrs": [],
        "layout": [],
        "radii": [],
        "speeds": [],
    }
    single = build_obstacles(layouts)
    for b, polys in enumerate(layouts):
        pos, radii = place_agents(g, single, b, n_agents, polys)
        goals = -pos + 0.5 * torch.randn(n_agents, 2, generator=g)  # across the square
        speeds = 1.0 + 0.5 * torch.rand(n_agents, generator=g)
        rec = record_rvo2(polys, pos, radii, goals, speeds, steps)
        for key in ("pos", "vel", "pref", "new"):
            rows[key].append(rec[key])
        rows["nbrs"] += rec["nbrs"]
        rows["layout"] += [polys] * steps
        rows["radii"].append(radii.expand(steps, -1))
        rows["speeds"].append(speeds.expand(steps, -1))
    out = {k: torch.cat(v) for k, v in rows.items() if k not in ("nbrs", "layout")}
    out["nbrs"], out["layout"] = rows["nbrs"], rows["layout"]
    return out


# --------------------------------------------------------------------------------------
# the processed geometry
# --------------------------------------------------------------------------------------


def test_processed_vertices_are_rvo2s_including_its_splits():
    g = torch.Generator().manual_seed(5)
    layouts = [random_layout(g, k) for k in range(8)]
    obst = build_obstacles(layouts)
    splits = 0
    for b, polys in enumerate(layouts):
        sim = rvo2_sim(polys)
        nv = sim.get_num_obstacle_vertices()
        assert int(obst.valid[b].sum()) == nv
        splits += nv - sum(len(p) for p in polys)
        for v in range(nv):
            p = sim.get_obstacle_vertex(v)
            assert (p.x, p.y) == tuple(obst.point[b, v].tolist()), (b, v)
            assert sim.get_next_obstacle_vertex(v) == int(obst.next[b, v])
            assert sim.get_prev_obstacle_vertex(v) == int(obst.prev[b, v])
    assert splits >= 8  # the kd-tree's splits are exercised


def test_convexity_and_directions_follow_add_obstacle():
    square = rect(0, 0, 1, 1)
    concave = [(0, 0), (2, 0), (2, 1), (1, 0.5), (0, 1)]  # the vertex (1, 0.5) is reflex
    obst = build_obstacles([[square, concave, [(3, 0), (3, 2)]]])
    assert obst.convex[0, :4].all()
    assert obst.convex[0, 4:9].tolist() == [True, True, True, False, True]
    assert obst.convex[0, 9:11].all()  # a segment is convex at both ends
    assert obst.direction[0, :4].tolist() == [[1, 0], [0, 1], [-1, 0], [0, -1]]
    assert obst.direction[0, 9:11].tolist() == [[0, 1], [0, -1]]


@pytest.mark.parametrize(
    ("layouts", "match"),
    [
        ([[[(0, 0)]]], r"layouts\[0\]\[0\]: expected at least 2 vertices"),
        ([[], [[(0, 0), (1, 0), (1, 0)]]], r"layouts\[1\]\[0\]: vertices 1 and 2 coincide"),
        ([[[(0, 0), (1, float("nan"))]]], r"layouts\[0\]\[0\]: vertices must be finite"),
        ([[[(0, 0, 1), (1, 1, 1)]]], r"layouts\[0\]\[0\]: expected a sequence of \(x, y\)"),
    ],
)
def test_bad_polygons_are_named(layouts, match):
    with pytest.raises(ValueError, match=match):
        build_obstacles(layouts)


def test_bad_obstacle_arguments_are_named():
    pos = torch.zeros(2, 3, 2)
    args = (
        pos,
        pos,
        pos,
        torch.full((2, 3), 0.3),
        torch.ones(2, 3),
        torch.ones(2, 3, dtype=torch.bool),
    )
    three = build_obstacles([[rect(1, 1, 2, 2)]] * 3)
    with pytest.raises(ValueError, match="obstacles: expected a batch of 1 or 2, got 3"):
        orca_velocities(*args, time_step=0.25, obstacles=three)
    with pytest.raises(ValueError, match="obstacles: expected dtype torch.float32"):
        orca_velocities(*args, time_step=0.25, obstacles=build_obstacles([[]], dtype=torch.float64))
    with pytest.raises(ValueError, match="obstacles: expected an ObstacleSet"):
        orca_velocities(*args, time_step=0.25, obstacles=[rect(1, 1, 2, 2)])
    with pytest.raises(ValueError, match="compile: the compiled ORCA has no obstacles"):
        orca_velocities(*args, time_step=0.25, obstacles=build_obstacles([[]]), compile=True)
    with pytest.raises(ValueError, match="time_horizon_obst"):
        orca_velocities(*args, time_step=0.25, obstacles=build_obstacles([[]]), time_horizon_obst=0)


# --------------------------------------------------------------------------------------
# agreement with RVO2 on recorded states
# --------------------------------------------------------------------------------------


@pytest.mark.slow
def test_matches_rvo2_step_by_step_on_recorded_states():
    s = recorded_states(n_layouts=12, n_agents=8, steps=40, seed=21)
    obst = build_obstacles(s["layout"])  # one (padded) set per row, of varying count
    assert obst.valid.sum(-1).unique().numel() > 1
    active = torch.ones(s["pos"].shape[:2], dtype=torch.bool)
    out, info = orca_velocities(
        s["pos"], s["vel"], s["pref"], s["radii"], s["speeds"], active,
        time_step=TIME_STEP, obstacles=obst, time_horizon_obst=TH_OBST, return_info=True,
    )  # fmt: skip
    # The obstacle neighbours, in RVO2's order (ties by its kd-tree's visiting order).
    rng = torch.tensor(TH_OBST) * s["speeds"] + s["radii"]
    idx, seen = _neighbors(obst, s["pos"][..., 0], s["pos"][..., 1], active, rng * rng)
    ours = [
        [idx[b, i][seen[b, i]].tolist() for i in range(idx.shape[1])] for b in range(idx.shape[0])
    ]
    assert ours == s["nbrs"]
    ref_counts = torch.tensor([[len(a) for a in row] for row in s["nbrs"]])
    _, _, num_obst = obstacle_lines(
        obst, s["pos"], s["vel"], s["radii"], s["speeds"], active, time_horizon_obst=TH_OBST
    )
    assert torch.equal(num_obst, ref_counts)
    diff = (out - s["new"]).abs().amax(-1)
    print(
        f"\n{diff.shape[0]} recorded states, {int(ref_counts.sum())} obstacle neighbours, "
        f"{info.needed_lp3.any(-1).float().mean():.1%} with linearProgram3, "
        f"max |dv| {float(diff.max()):.3g} m/s, {float((diff == 0).float().mean()):.2%} bitwise"
    )
    assert float(diff.max()) <= 1e-5
    assert (ref_counts > 0).float().mean() > 0.5  # obstacles are in view most of the time
    assert info.needed_lp3.any()


def test_neighbour_order_is_rvo2s_at_corners():
    """Agents off a corner see both edges at the same distance: RVO2's kd-tree visiting
    order decides, and the lines follow it."""
    g = torch.Generator().manual_seed(3)
    layouts = [random_layout(g, k) for k in range(3)]
    obst = build_obstacles(layouts)
    compared = ties = 0
    for b, polys in enumerate(layouts):
        pos, radii = place_agents(g, obst, b, 10, polys)
        sim = rvo2_sim(polys)
        for i in range(10):
            sim.add_agent(pos[i].tolist(), 10.0, 10, 5.0, TH_OBST, float(radii[i]), 1.0)
        sim.do_step()
        one = ObstacleSet(*(t[b : b + 1] for t in obst))
        speeds = torch.ones(1, 10)
        th = torch.tensor(TH_OBST)
        rng = th * speeds + radii[None]
        idx, seen = _neighbors(
            one, pos[None, :, 0], pos[None, :, 1], torch.ones(1, 10, dtype=torch.bool), rng * rng
        )
        for i in range(10):
            ref = [
                sim.get_agent_obstacle_neighbor(i, k)
                for k in range(sim.get_agent_num_obstacle_neighbors(i))
            ]
            ours = idx[0, i][seen[0, i]].tolist()
            assert ours == ref, (b, i)
            compared += 1
            d = segment_distances(one, ours, pos[i])
            ties += int(any(abs(a - c) < 1e-9 for a, c in zip(d, d[1:])))
    assert compared == 30 and ties > 0


def test_agents_see_no_obstacle_far_away_or_from_behind():
    wall = [(0.0, 0.0), (2.0, 0.0)]  # a segment: seen from both sides, as two edges
    block = rect(10.0, 10.0, 11.0, 11.0)
    obst = build_obstacles([[wall, block]])
    pos = torch.tensor([[[1.0, -1.0], [1.0, 1.0], [1.0, 7.0]]])
    active = torch.ones(1, 3, dtype=torch.bool)
    vel = torch.zeros(1, 3, 2)
    _, pushed, num = obstacle_lines(
        obst, pos, vel, torch.full((1, 3), 0.3), torch.ones(1, 3), active, time_horizon_obst=TH_OBST
    )
    assert num.tolist() == [[1, 1, 0]]  # one side of the wall each; range 5.3 m
    # Heading into the wall the agent stops short of it; along it, it keeps its speed.
    pref = torch.tensor([[[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]]])
    out = orca_velocities(
        pos,
        vel,
        pref,
        torch.full((1, 3), 0.3),
        torch.ones(1, 3),
        active,
        time_step=0.25,
        obstacles=obst,
    )
    assert 0.0 < float(out[0, 0, 1]) < 0.7 / TH_OBST + 1e-6
    assert torch.equal(out[0, 1], pref[0, 1])


def test_without_obstacles_in_range_the_result_is_the_agent_only_one():
    s = recorded_states(n_layouts=1, n_agents=6, steps=3, seed=2)
    far = build_obstacles([[rect(100.0, 100.0, 101.0, 101.0)]])
    none = build_obstacles([[]])
    active = torch.ones(s["pos"].shape[:2], dtype=torch.bool)
    args = (s["pos"], s["vel"], s["pref"], s["radii"], s["speeds"], active)
    plain = orca_velocities(*args, time_step=TIME_STEP)
    for obst in (far, none):
        assert torch.equal(orca_velocities(*args, time_step=TIME_STEP, obstacles=obst), plain)


def test_inactive_agents_and_padding_are_inert():
    s = recorded_states(n_layouts=2, n_agents=6, steps=2, seed=4)
    obst = build_obstacles(s["layout"])
    active = torch.ones(s["pos"].shape[:2], dtype=torch.bool)
    active[:, -2:] = False
    args = [s["pos"].clone(), s["vel"], s["pref"], s["radii"], s["speeds"], active]
    out = orca_velocities(*args, time_step=TIME_STEP, obstacles=obst)
    args[0][:, -2:] = float("nan")  # inactive slots are never read
    again = orca_velocities(*args, time_step=TIME_STEP, obstacles=obst)
    assert torch.equal(out, again) and (out[:, -2:] == 0).all()
    # A row solved alone (its own obstacle set) gives the same bits as in the batch.
    one = ObstacleSet(*(t[1:2] for t in obst))
    alone = orca_velocities(*(a[1:2] for a in args), time_step=TIME_STEP, obstacles=one)
    assert torch.equal(alone, out[1:2])
