"""Workers at work on a site: they cross, shuttle between a stack and the work face, stand
or wander at work spots (casn_marl.behaviours), by layout and by config."""

from __future__ import annotations

import pytest
import torch
from site_helpers import obstacle_gap

from casn_marl import CrowdConfig, CrowdWorld
from casn_marl.behaviours import WORK_SPOT_RADIUS
from casn_marl.humans import make_human_policy
from casn_marl.layouts import layout_from_dict, load_layout
from casn_marl.world import HostCrowdWorld
from casn_marl.world.rules import advance_waypoints

NORMAL, LOAD, ACTIVE = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def run(world, seeds, steps):
    """Reset ``world`` with ``seeds`` and step it, the robot standing still: positions
    ``[T + 1, B, N, 2]`` and plan indices ``[T + 1, B, N]``."""
    world.reset(torch.as_tensor(seeds))
    stand = torch.zeros(world.batch_size, dtype=torch.int64)
    pos, index = [world.position.clone()], [world.waypoint_index.clone()]
    for _ in range(steps):
        world.step(stand)
        pos.append(world.position.clone())
        index.append(world.waypoint_index.clone())
    return torch.stack(pos), torch.stack(index)


def site(type_mix, n=6, batch=3, **kw):
    """A site world of one type mostly; the robot stays out of the way (long episodes)."""
    config = CrowdConfig(n_humans=n, layout="site", type_mix=type_mix, time_limit=60.0, **kw)
    return CrowdWorld(config, batch)


def test_a_worker_at_its_goal_takes_the_next_point_of_its_plan():
    # Three workers of one env: one at its goal mid-plan, one at the last point of a loop,
    # one at the last point of a one-way plan; a fourth away from its goal.
    plan = torch.tensor([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]).expand(1, 4, 3, 2)
    index = torch.tensor([[0, 2, 2, 1]])
    goal = plan[0, 0][index[0]][None]  # each worker's current point
    position = goal + torch.tensor([0.1, 0.0])
    position[0, 3] = torch.tensor([5.0, 5.0])
    count = torch.full((1, 4), 3)
    loop = torch.tensor([[True, True, False, True]])
    radius = torch.full((1, 4), 0.3)
    new_goal, new_index, final, moved = advance_waypoints(
        position, radius, goal, plan, count, index, loop, torch.tensor([True])
    )
    assert new_index.tolist() == [[1, 0, 2, 1]]
    assert torch.equal(new_goal[0, :2], torch.tensor([[1.0, 0.0], [0.0, 0.0]]))
    assert torch.equal(new_goal[0, 2:], goal[0, 2:])
    assert moved.tolist() == [[True, True, False, False]]
    assert final.tolist() == [[False, False, True, False]]  # a loop never ends
    # An env that did not step keeps its plans; a worker without a plan is always final.
    _, idx, _, moved = advance_waypoints(
        position, radius, goal, plan, count, index, loop, torch.tensor([False])
    )
    assert torch.equal(idx, index) and not moved.any()
    _, _, final, _ = advance_waypoints(
        position, radius, goal, plan, torch.zeros_like(count), index, loop, torch.tensor([True])
    )
    assert final.all()


def test_load_carriers_shuttle_between_the_stacks_and_the_face_and_back():
    world = site(LOAD, n=4, batch=2)
    pos, index = run(world, [3, 4], 200)
    shuttle = world.active & (world.worker_type == 1)
    assert bool(shuttle.all()) and bool(world.waypoint_loop[shuttle].all())
    count = world.waypoint_count[shuttle]
    assert (count == 6).all()  # two waypoints there and back, the goal and the start
    # Each worker walked its plan: its index went up to the last point and back to 0.
    went = index[:, shuttle]  # [T, S]
    assert int(went.max()) == 5
    wrapped = ((went[1:] == 0) & (went[:-1] == 5)).any(0)
    assert bool(wrapped.any())
    # Those that went round came back near their start (the plan's last point).
    start = pos[0][shuttle]
    for s in wrapped.nonzero().squeeze(1).tolist():
        near = (pos[:, shuttle][:, s] - start[s]).norm(dim=-1).min()
        assert float(near) < 0.3
    # They crossed the site between the stacks (x < -3) and the face (x > 3).
    x = pos[:, shuttle][..., 0]
    assert bool((x.amin(0) < -2.9).all() and (x.amax(0) > 2.9).all())


def test_standing_workers_stay_still_at_their_spots_clear_of_the_obstacles():
    world = site(ACTIVE, n=6, batch=3, worker_behaviour={"in_activity": "stand"})
    pos, _ = run(world, [0, 1, 2], 40)
    act = world.active
    assert bool(world.static[act].all()) and not bool(world.waypoint_count.any())
    assert torch.equal(pos[-1][act], pos[0][act]) and torch.equal(world.goal[act], pos[0][act])
    layout = load_layout("site")
    spots = torch.tensor([p for r in layout.routes["in_activity"] for p in r.work_spots])
    d = (pos[0][act][:, None] - spots[None]).norm(dim=-1).amin(-1)
    assert float(d.max()) <= WORK_SPOT_RADIUS + 1e-5
    assert float(obstacle_gap(layout.polygons, pos[0][act], world.radius[act]).min()) > 0


def test_wandering_workers_move_within_their_area():
    world = site(ACTIVE, n=6, batch=3, worker_behaviour={"in_activity": "wander"})
    pos, index = run(world, [0, 1, 2], 120)
    act = world.active
    assert not bool(world.static[act].any()) and bool(world.waypoint_loop[act].all())
    away = (pos - pos[0]).norm(dim=-1)[:, act]  # [T, A] from the start (the spot)
    assert float(away.max()) <= 0.5 + 0.05  # the route's wander_radius, and ORCA's slack
    assert bool((away.amax(0) > 0.05).all())  # every one moved
    assert bool((index[:, act].amax(0) >= 1).all())
    speed = (pos[1:] - pos[:-1]).norm(dim=-1)[:, act] / world.config.time_step
    assert float(speed.max()) <= 0.3 + 1e-5  # slowly: the route's wander_speed
    gap = obstacle_gap(
        load_layout("site").polygons,
        pos[:, act].reshape(-1, 2),
        world.radius[act].repeat(pos.shape[0]),
    )
    assert float(gap.min()) > -0.02


def test_the_config_changes_what_each_type_does():
    seeds = torch.tensor([5, 6, 7])
    plans = {}
    for label, behaviour in (
        ("default", None),
        ("cross", {"load_carrying": "cross", "in_activity": "wander"}),
    ):
        world = site((0.0, 0.5, 0.5), n=8, worker_behaviour=behaviour)
        world.reset(seeds)
        plans[label] = world
    a, b = plans["default"], plans["cross"]
    assert torch.equal(a.worker_type, b.worker_type)
    load = a.active & (a.worker_type == 1)
    active = a.active & (a.worker_type == 2)
    assert bool(load.any() and active.any())
    # Load carriers: a shuttle loop by default, one way by the waypoints when crossing.
    assert (a.waypoint_count[load] == 6).all() and a.waypoint_loop[load].all()
    assert (b.waypoint_count[load] == 3).all() and not b.waypoint_loop[load].any()
    # In-activity workers on site: the route's (stand by the stacks, wander at the face)
    # by default; all wander when the config says so.
    assert (b.waypoint_count[active] == 4).all() and not b.static[active].any()
    assert bool(a.static[active].any())
    # One way: a crossing load carrier is done at its goal only, never at a waypoint.
    config = b.config.replace(episode_end="workers", type_mix=LOAD, n_humans=3)
    world = CrowdWorld(config, 2)
    world.reset(torch.tensor([1, 2]))
    reached_index = []
    for _ in range(200):
        world.step(torch.zeros(2, dtype=torch.int64))
        reached_index.append(world.waypoint_index[world.reached])
    reached_index = torch.cat(reached_index)
    assert reached_index.numel() and (reached_index == 2).all()


def test_shuttles_and_wanderers_are_never_done_in_the_multi_agent_mode():
    world = site(LOAD, n=3, batch=2, episode_end="workers")
    world.reset(torch.tensor([3, 4]))
    wrapped = torch.zeros_like(world.active)
    for _ in range(200):
        before = world.waypoint_index.clone()
        result = world.step(torch.zeros(2, dtype=torch.int64))
        wrapped |= (before == 5) & (world.waypoint_index == 0)
        assert not result.worker_terminated.any()
    assert bool(wrapped.any())  # some went all the way round: at every point, never done


def test_the_crowd_is_a_function_of_seed_and_config_in_any_batch():
    a = site((0.2, 0.4, 0.4), n=8, batch=3, worker_behaviour={"in_activity": "wander"})
    b = site((0.2, 0.4, 0.4), n=8, batch=2, worker_behaviour={"in_activity": "wander"})
    pos_a, idx_a = run(a, [11, 12, 13], 60)
    pos_b, idx_b = run(b, [13, 11], 60)
    assert torch.equal(pos_a[:, 2], pos_b[:, 0]) and torch.equal(pos_a[:, 0], pos_b[:, 1])
    assert torch.equal(idx_a[:, 2], idx_b[:, 0])
    assert bool((idx_a > 0).any())  # the plans advanced


def test_the_open_world_has_no_plans_and_old_state_dicts_load():
    world = CrowdWorld(CrowdConfig(n_humans=5), 2)
    world.reset(torch.tensor([1, 2]))
    assert world.waypoints.shape == (2, 5, 0, 2) and not world._plans
    state = world.state_dict()
    old = {k: v for k, v in state.items() if not k.startswith("waypoint")}
    twin = CrowdWorld(CrowdConfig(n_humans=5), 2)
    twin.load_state_dict(old)
    for _ in range(5):
        world.step(torch.tensor([3, 7]))
        twin.step(torch.tensor([3, 7]))
    assert torch.equal(world.position, twin.position)
    # A site's plans travel in its state_dict, whatever W the loading world had.
    site_world = site(LOAD, n=4, batch=2)
    site_world.reset(torch.tensor([3, 4]))
    for _ in range(30):
        site_world.step(torch.zeros(2, dtype=torch.int64))
    restored = CrowdWorld(site_world.config, 2)
    restored.load_state_dict(site_world.state_dict())
    assert torch.equal(restored.waypoint_index, site_world.waypoint_index) and restored._plans
    for _ in range(40):
        site_world.step(torch.zeros(2, dtype=torch.int64))
        restored.step(torch.zeros(2, dtype=torch.int64))
    assert torch.equal(restored.position, site_world.position)
    assert torch.equal(restored.goal, site_world.goal)


def test_a_reset_with_another_layout_writes_that_layouts_plans():
    world = CrowdWorld(CrowdConfig(n_humans=6, time_limit=60.0), 2)  # open: W = 0
    stage = world.config.replace(layout="site", type_mix=LOAD)
    world.reset(torch.tensor([3, 4]), config=stage)
    assert world.waypoints.shape[2] == 6 and (world.waypoint_count[world.active] == 6).all()
    twin = site(LOAD, n=6, batch=2)
    twin.reset(torch.tensor([3, 4]))
    for k in ("waypoints", "waypoint_count", "waypoint_loop", "goal", "static", "v_pref"):
        assert torch.equal(getattr(world, k), getattr(twin, k)), k
    for _ in range(30):
        world.step(torch.zeros(2, dtype=torch.int64))
    assert bool((world.waypoint_index > 0).any())
    world.reset(torch.tensor([1]), torch.tensor([0]))  # back to the open world in env 0
    assert not world.waypoint_count[0].any() and world.waypoint_count[1].any()


def test_banked_and_host_stepped_crowds_follow_their_plans_exactly():
    config = CrowdConfig(n_humans=6, layout="site", type_mix=(0.2, 0.5, 0.3), time_limit=40.0)
    config = config.replace(worker_behaviour={"in_activity": "wander"})
    seeds = torch.tensor([21, 22, 23])
    live = CrowdWorld(config, 3)
    banked = CrowdWorld(config, 3)
    banked.prefetch(seeds)
    assert bool(banked.prefetched(seeds).all())
    pos_live, idx_live = run(live, seeds, 150)
    pos_bank, idx_bank = run(banked, seeds, 150)
    assert bool((banked._bank_chunk >= 0).all())  # played from the bank to the end
    assert torch.equal(pos_live, pos_bank) and torch.equal(idx_live, idx_bank)
    assert bool((idx_live > 0).any())
    host = HostCrowdWorld(config, 1)
    pos_host, idx_host = run(host, seeds[1:2], 150)
    assert torch.equal(pos_host[:, 0], pos_live[:, 1]) and torch.equal(
        idx_host[:, 0], idx_live[:, 1]
    )


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        ("behaviour", "fly", r"workers\.normal\[0\]\.behaviour: unknown 'fly'"),
        (
            "work_spots",
            [[0.5, 0.5]],
            r"workers\.normal\[0\]\.work_spots\[0\]: \[0\.5, 0\.5\] lies inside",
        ),
        ("work_spots", [[0.5]], r"workers\.normal\[0\]\.work_spots\[0\]: expected \[x, y\]"),
        ("wander_radius", 0, r"workers\.normal\[0\]\.wander_radius: expected a value in"),
        ("wander_speed", "slow", r"workers\.normal\[0\]\.wander_speed: expected a finite"),
    ],
)
def test_bad_behaviour_fields_name_the_file_and_the_field(path, value, match):
    route = {"spawn": {"rect": [-2, -2, -1, 2]}, "goal": {"rect": [2, -2, 3, 2]}, path: value}
    data = {
        "obstacle": [{"kind": "column", "vertices": [[0, 0], [1, 0], [1, 1], [0, 1]]}],
        "workers": {"normal": [route]},
    }
    with pytest.raises(ValueError, match=r"^mine\.toml: " + match):
        layout_from_dict(data, source="mine.toml")


def test_work_spots_stand_for_spawn_and_goal_and_waypoints_must_be_reachable():
    column = {"kind": "column", "vertices": [[0, 0], [1, 0], [1, 1], [0, 1]]}
    layout = layout_from_dict(
        {"obstacle": [column], "workers": {"in_activity": [{"work_spots": [[2, 2], [-1, -1]]}]}},
        source="mine.toml",
    )
    route = layout.routes["in_activity"][0]
    assert route.spawn == route.goal and len(route.spawn) == 2
    with pytest.raises(
        ValueError, match=r"in_activity\[0\]\.spawn: missing \(give it, or work_spots\)"
    ):
        layout_from_dict(
            {"obstacle": [column], "workers": {"in_activity": [{}]}}, source="mine.toml"
        )
    # A shuttle's waypoint walled in (a closed box around it) cannot be reached.
    ring = [
        {"kind": "wall", "vertices": [[3, 3], [8, 3]]},
        {"kind": "wall", "vertices": [[8, 3], [8, 8]]},
        {"kind": "wall", "vertices": [[8, 8], [3, 8]]},
        {"kind": "wall", "vertices": [[3, 8], [3, 3]]},
    ]
    shuttle = {
        "spawn": {"rect": [-2, -2, -1, 2]},
        "goal": {"rect": [2, -2, 3, 2]},
        "behaviour": "shuttle",
        "waypoints": [[5.5, 5.5]],
    }
    with pytest.raises(
        ValueError, match=r"load_carrying\[0\]\.waypoints\[0\]: \[5\.5, 5\.5\] cannot be reached"
    ):
        layout_from_dict(
            {
                "obstacle": [column, *ring],
                "workers": {"load_carrying": [shuttle]},
                "bounds": [-4, -4, 10, 10],
            },
            source="mine.toml",
        )


@pytest.mark.slow
def test_orca_and_rvo2_agree_over_whole_episodes_on_site_with_behaviours_on():
    pytest.importorskip("pyrvo")
    config = CrowdConfig(
        n_humans=[6, 10], layout="site", type_mix=(0.2, 0.4, 0.4),
        worker_behaviour={"in_activity": "wander"},
    )  # fmt: skip
    out = {}
    for name in ("orca", "rvo2"):
        world = CrowdWorld(config, 3, human_policy=make_human_policy(name, config))
        out[name] = run(world, torch.tensor([500, 501, 502]), 97)
    (ours, idx), (ref, ref_idx) = out["orca"], out["rvo2"]
    assert bool((idx > 0).any())  # goals switched along the way
    assert torch.equal(idx, ref_idx)
    assert float((ours - ref).abs().amax()) <= 1e-4


def test_the_host_step_ends_one_way_plans_as_the_torch_world_does():
    config = CrowdConfig(
        n_humans=4, layout="site", type_mix=(0.3, 0.7, 0.0), episode_end="workers",
        worker_behaviour={"load_carrying": "cross"}, worker_reward="progress",
    )  # fmt: skip
    host, torch_world = HostCrowdWorld(config, 1), CrowdWorld(config, 1)
    assert host.host_step
    for w in (host, torch_world):
        w.reset(torch.tensor([2]))
    rewards = []
    for _ in range(120):
        a = host.step(torch.zeros(1, dtype=torch.int64))
        b = torch_world.step(torch.zeros(1, dtype=torch.int64))
        assert torch.equal(a.worker_reward, b.worker_reward)
        assert torch.equal(a.worker_terminated, b.worker_terminated)
        rewards.append(a.worker_reward)
        if bool(b.done.all()):
            break
    assert torch.equal(host.position, torch_world.position)
    assert torch.equal(host.waypoint_index, torch_world.waypoint_index)
    assert bool(torch_world.reached.any())


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ("wander", r"worker_behaviour: expected a table of worker type -> behaviour"),
        ({"forklift": "cross"}, r"worker_behaviour\.forklift: unknown worker type"),
        ({"normal": "run"}, r"worker_behaviour\.normal: unknown behaviour 'run'"),
    ],
)
def test_bad_worker_behaviours_name_the_field(value, match):
    with pytest.raises(ValueError, match=match):
        CrowdConfig(layout="site", worker_behaviour=value)
    config = CrowdConfig(worker_behaviour={"in_activity": "wander", "normal": "cross"})
    assert config.worker_behaviour == {"normal": "cross", "in_activity": "wander"}
    assert config.replace(n_humans=3).worker_behaviour == config.worker_behaviour
