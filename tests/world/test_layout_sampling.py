"""Starts and goals sampled in a layout's regions: by seed, never inside an obstacle."""

from __future__ import annotations

import pytest
import torch
from site_helpers import edge_distance

import casn_marl.layout_sampling as sampling
from casn_marl import CrowdConfig
from casn_marl.layout_sampling import sample_layout_crowd, sample_robot
from casn_marl.layouts import CIRCLE, Layout, Region, Route, inside_obstacles, load_layout


def in_regions(t, rows, pts):
    """``[P]`` bool: ``pts`` ``[P, 2]`` lie in the region rows ``rows`` ``[P, K]`` (-1 pad)."""
    ok = torch.zeros(pts.shape[0], dtype=torch.bool)
    for k in range(rows.shape[1]):
        r = rows[:, k]
        kind, p0, p1, p2, p3 = t.regions[r.clamp_min(0)].double().unbind(-1)
        x, y = pts.double().unbind(-1)
        box = (x >= p0 - 1e-5) & (x <= p2 + 1e-5) & (y >= p1 - 1e-5) & (y <= p3 + 1e-5)
        disc = (x - p0) ** 2 + (y - p1) ** 2 <= p2**2 + 1e-5
        ok |= (r >= 0) & torch.where(kind == CIRCLE, disc, box)
    return ok


def route_rows(t, route, role):
    """``[P, K]`` the region rows of role ``role + 2 * route`` of each route (-1 pad)."""
    want = role + 2 * route
    member = t.region_role[None] == want[:, None]
    idx = torch.arange(t.regions.shape[0]).expand_as(member)
    return torch.where(member, idx, -1)


@pytest.mark.parametrize("name", ["corridor", "room", "site"])
@pytest.mark.parametrize("static", [False, True])
def test_workers_start_and_go_inside_their_routes_never_inside_an_obstacle(name, static):
    layout = load_layout(name)
    t = layout.tensors()
    config = CrowdConfig(n_humans=[6, 10], static_in_activity=static)
    out = sample_layout_crowd(t, config, torch.arange(100))
    c = out.crowd
    act = c.active
    assert act.sum(-1).unique().tolist() == [6, 10]
    route = out.route[act]
    assert (out.route[~act] == -1).all() and (route >= 0).all()
    assert torch.equal(t.route_type[route], c.worker_type[act])  # each type its own routes
    for pts, role in ((c.position[act], 2), (c.goal[act], 3)):
        radius = c.radius[act].double()
        assert not inside_obstacles(layout.polygons, pts).any()
        assert (edge_distance(layout.polygons, pts) > radius).all()
        assert in_regions(t, route_rows(t, route, role), pts).all()
    if static:
        still = c.static & act
        assert still.any() and torch.equal(c.goal[still], c.position[still])
    # Spaced as CrowdNav spaces them: no two workers' discs overlap at the start.
    d = (c.position[:, :, None] - c.position[:, None]).norm(dim=-1)
    gap = d - c.radius[:, :, None] - c.radius[:, None]
    pair = act[:, :, None] & act[:, None] & ~torch.eye(10, dtype=torch.bool)
    assert float(gap[pair].min()) > 0.0


@pytest.mark.parametrize("name", ["corridor", "room", "site"])
def test_no_episode_of_the_test_cases_starts_with_a_worker_on_the_robot(name):
    """At the tables' 10 workers, on the first test block: every worker's disc starts
    clear of the robot's (a start drawn inside the robot is a collision before any
    action; a layout whose goal regions lack room for the spacing draws such starts)."""
    from casn_marl import CrowdWorld

    w = CrowdWorld(None, 500, n_humans=10, layout=name, human_policy=None)
    w.reset(torch.arange(500) + 1000)
    s = w.state()
    gap = (s.position - s.robot_position[:, None]).norm(dim=-1) - s.radius - s.robot_radius[:, None]
    assert float(gap[s.active].min()) > 0.0


def test_each_crowd_is_a_pure_function_of_its_seed_in_any_batch():
    t = load_layout("site").tensors()
    config = CrowdConfig(n_humans=[5, 8])
    seeds = torch.tensor([40, 7, 1234, 99, 7])
    whole = sample_layout_crowd(t, config, seeds)
    again = sample_layout_crowd(t, config, seeds.flip(0))
    one = sample_layout_crowd(t, config, seeds[2:3])
    assert torch.equal(whole.crowd.position, again.crowd.position.flip(0))
    assert torch.equal(whole.crowd.goal[2:3], one.crowd.goal)
    assert torch.equal(whole.crowd.position[1], whole.crowd.position[4])
    assert not torch.equal(whole.crowd.position[0], whole.crowd.position[1])


def test_candidates_are_drawn_once_however_crowded(monkeypatch):
    """No rejection loop: one draw of all candidates, sparse or too dense alike; a crowd
    too dense for its regions still keeps out of the obstacles."""
    calls = []
    real = sampling.uniform

    def counting(*args, **kwargs):
        calls.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(sampling, "uniform", counting)
    layout = load_layout("corridor")
    t = layout.tensors()
    for n in (2, 24):
        calls.clear()
        c = sample_layout_crowd(t, CrowdConfig(n_humans=n), torch.arange(64)).crowd
        assert calls == [sampling._S_LAYOUT_WORKER]
        pts = torch.cat((c.position[c.active], c.goal[c.active]))
        r = torch.cat((c.radius[c.active], c.radius[c.active])).double()
        assert (edge_distance(layout.polygons, pts) > r).all()


def test_the_robot_is_placed_in_its_regions_clear_of_obstacles():
    layout = load_layout("room")
    t = layout.tensors()
    start, goal = sample_robot(t, torch.arange(50), 0.3)
    for pts, role in ((start, 0), (goal, 1)):
        rows = torch.where(t.region_role == role, torch.arange(t.regions.shape[0]), -1)
        assert in_regions(t, rows.expand(50, -1), pts).all()
        assert (edge_distance(layout.polygons, pts) > 0.3).all()
    assert start.unique(dim=0).shape[0] == 50  # spread, by seed
    with pytest.raises(ValueError, match="no \\[robot\\] start and goal regions"):
        sample_robot(load_layout("open").tensors(), torch.arange(2), 0.3)


def test_layouts_that_cannot_place_workers_are_named():
    with pytest.raises(ValueError, match="has no \\[\\[workers.<type>\\]\\] routes"):
        sample_layout_crowd(load_layout("open"), CrowdConfig(), torch.arange(2))
    # A route whose regions are all but covered by a block: no candidate clears it (a
    # file would not pass the path check: the Layout is built unchecked).
    block = ((-2.0, -2.0), (2.0, -2.0), (2.0, 2.0), (-2.0, 2.0))
    route = Route(
        (Region("rect", (1.9, -1.0, 2.05, 1.0)),), (Region("rect", (3.0, 3.0, 4.0, 4.0)),)
    )
    tight = Layout("tight", polygons=(block,), kinds=("block",), routes={"normal": (route,)})
    with pytest.raises(ValueError, match="none of 48 candidates of worker 0 clears the obstacles"):
        sample_layout_crowd(tight, CrowdConfig(n_humans=1), torch.arange(4))


def _corridor_with_a_vehicle_in_the_lane(tmp_path) -> str:
    """The corridor with a vehicle driving up and down its west lane, through the
    workers' spawn regions and past the robot's start (a layout file)."""
    text = open(load_layout("corridor").source).read().replace('"corridor"', '"lane"', 1)
    text += (
        "\n[[equipment]]\nkind = 'forklift'\nradius = 0.3\nspeed = 0.5\n"
        "route = [[-0.6, -5.0], [-0.6, 5.0]]\n"
    )
    path = tmp_path / "lane.toml"
    path.write_text(text)
    return str(path)


def test_starts_keep_clear_of_the_vehicles_at_time_zero(tmp_path):
    """The robot's and the workers' starts keep the radius sum plus the 0.2 m spacing
    from every vehicle where the world places it at reset; the vehicles then move on."""
    from casn_marl import CrowdWorld
    from casn_marl.layout_sampling import vehicle_starts

    lane = _corridor_with_a_vehicle_in_the_lane(tmp_path)
    w = CrowdWorld(None, 300, n_humans=[2, 5], layout=lane, human_policy=None)
    seeds = torch.arange(300) + 11
    w.reset(seeds)
    vehicles, v_radius = vehicle_starts(w.config, seeds)
    assert torch.allclose(vehicles, w.equipment_position, atol=1e-5)  # where the world puts it
    d = torch.linalg.vector_norm(w.position[:, :, None] - vehicles[:, None], dim=-1)
    gap = torch.where(w.active[..., None], d - w.radius[..., None] - v_radius[:, None], 1.0)
    assert float(gap.min()) >= 0.2 - 1e-5
    d = torch.linalg.vector_norm(w.robot_position[:, None] - vehicles, dim=-1)
    assert float((d - w.robot_radius[:, None] - v_radius).min()) >= 0.2 - 1e-5
    # The lane's vehicle passes the spawn regions: without the rule, starts there would
    # be drawn where it stands (the same candidates, tested without it).
    t = load_layout(lane).tensors()
    blind = sample_layout_crowd(t, w.config, seeds, robot_start=w.robot_position.clone(),
                                robot_goal=w.robot_goal.clone())  # fmt: skip
    d = torch.linalg.vector_norm(blind.crowd.position[:, :, None] - vehicles[:, None], dim=-1)
    hit = (d - blind.crowd.radius[..., None] - v_radius[:, None] < 0) & blind.crowd.active[
        ..., None
    ]
    assert bool(hit.any())
    # A layout without equipment has none to keep clear of.
    assert vehicle_starts(CrowdConfig(layout="corridor"), seeds) is None
    assert vehicle_starts(CrowdConfig(), seeds) is None
