"""The robot among static obstacles: each env's own obstacles (per reset's layout), the
robot's obstacle rows and lidar against brute-force references, obstacle collisions, and
the machinery (bank, host stepper, state_dict) around them."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from casn_marl import CrowdConfig, CrowdWorld
from casn_marl.algorithms.sarl import sarl_lookahead
from casn_marl.metrics import COLLISION_KEYS, summarize
from casn_marl.models import SARLValueNet
from casn_marl.world import HostCrowdWorld
from casn_marl.world.obstacles import Obstacles, layout_segments, lidar, obstacle_rows


def random_segments(rng, b, s):
    """``b`` random layouts of up to ``s`` segments each (a random count is valid)."""
    ends = torch.tensor(rng.uniform(-4, 4, size=(b, s, 2, 2)), dtype=torch.float64)
    count = rng.integers(0, s + 1, size=b)
    mask = torch.arange(s)[None] < torch.tensor(count)[:, None]
    return Obstacles(ends, mask)


def reference_rows(p, rot, radius, segments, mask, k):
    """The K nearest segments' rows, one segment at a time in numpy."""
    c, s = math.cos(rot), math.sin(rot)
    found = []
    for (a, b), valid in zip(segments, mask, strict=True):
        if not valid:
            continue
        d = b - a
        t = np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0)
        rel = a + t * d - p
        found.append((np.hypot(*rel), rel))
    found.sort(key=lambda x: x[0])
    rows, row_mask = np.zeros((k, 11)), np.zeros(k, dtype=bool)
    for i, (dist, rel) in enumerate(found[:k]):
        x, y = rel
        rows[i, :7] = [x * c + y * s, y * c - x * s, 0, 0, 0, dist, radius]
        row_mask[i] = True
    return rows, row_mask


def reference_lidar(p, rot, segments, mask, beams, max_range):
    """Free range per beam: every beam against every segment, in numpy."""
    out = np.full(beams, max_range)
    for j in range(beams):
        u = np.array(
            [math.cos(rot + 2 * math.pi * j / beams), math.sin(rot + 2 * math.pi * j / beams)]
        )
        for (a, b), valid in zip(segments, mask, strict=True):
            if not valid:
                continue
            e, w = b - a, a - p
            den = u[0] * e[1] - u[1] * e[0]
            if den == 0:
                continue
            t = (w[0] * e[1] - w[1] * e[0]) / den
            f = (w[0] * u[1] - w[1] * u[0]) / den
            if t >= 0 and 0 <= f <= 1:
                out[j] = min(out[j], t)
    return out


def test_obstacle_rows_match_a_brute_force_reference_on_random_layouts():
    rng = np.random.default_rng(0)
    b, s, k = 64, 12, 8
    obstacles = random_segments(rng, b, s)
    p = torch.tensor(rng.uniform(-3, 3, size=(b, 2)), dtype=torch.float64)
    rot = torch.tensor(rng.uniform(-math.pi, math.pi, size=b), dtype=torch.float64)
    radius = torch.full((b,), 0.3, dtype=torch.float64)
    rows, mask = obstacle_rows(p, radius, rot.cos(), rot.sin(), obstacles, k, True)
    assert rows.shape == (b, k, 11) and mask.shape == (b, k)
    for e in range(b):
        want, want_mask = reference_rows(
            p[e].numpy(), float(rot[e]), 0.3, obstacles.segments[e].numpy(), obstacles.mask[e]
            .numpy(), k,
        )  # fmt: skip
        np.testing.assert_array_equal(mask[e].numpy(), want_mask)
        np.testing.assert_allclose(rows[e].numpy(), want, atol=1e-12)
    # Fewer segments than rows: padded with masked zero rows.
    few, few_mask = obstacle_rows(p, radius, rot.cos(), rot.sin(), obstacles, s + 3, False)
    assert few.shape == (b, s + 3, 7) and not few_mask[:, s:].any() and not few[:, s:].any()


def test_lidar_matches_a_brute_force_ray_cast_on_random_layouts():
    rng = np.random.default_rng(1)
    b, s, beams, max_range = 32, 10, 24, 4.0
    obstacles = random_segments(rng, b, s)
    p = torch.tensor(rng.uniform(-3, 3, size=(b, 2)), dtype=torch.float64)
    rot = torch.tensor(rng.uniform(-math.pi, math.pi, size=b), dtype=torch.float64)
    ranges = lidar(p, rot, obstacles, beams, max_range)
    assert ranges.shape == (b, beams)
    hits = 0
    for e in range(b):
        want = reference_lidar(
            p[e].numpy(), float(rot[e]), obstacles.segments[e].numpy(),
            obstacles.mask[e].numpy(), beams, max_range,
        )  # fmt: skip
        np.testing.assert_allclose(ranges[e].numpy(), want, atol=1e-9)
        hits += int((want < max_range).sum())
    assert hits > b  # the layouts are hit, not only out of range


def corridor_world(**kw):
    config = CrowdConfig(n_humans=0, layout="corridor", robot_action="continuous", **kw)
    world = CrowdWorld(config, 2, human_policy="orca")
    world.reset(torch.tensor([3, 4]))
    return world


def test_a_world_with_obstacles_observes_them_and_open_has_no_obstacle_key():
    open_world = CrowdWorld(CrowdConfig(n_humans=5), 2)
    open_world.reset(torch.tensor([1, 2]))
    assert open_world.obstacles is None
    assert set(open_world.robot_observation()) == {"robot_state", "workers", "worker_mask"}
    world = CrowdWorld(CrowdConfig(n_humans=5, layout="site"), 2)
    world.reset(torch.tensor([1, 2]))
    obs = world.robot_observation()
    assert obs["obstacles"].shape == (2, 8, 11) and bool(obs["obstacle_mask"].all())
    # the rows are the nearest of the site's segments, nearest first
    distance = obs["obstacles"][..., 5]
    assert bool((distance[:, 1:] >= distance[:, :-1]).all())
    segments = layout_segments(world.obstacles.polygons[0])
    assert world.obstacles.segment_mask[0].sum() == len(segments)
    for view, keys in [
        ("lidar", {"lidar"}),
        ("both", {"obstacles", "obstacle_mask", "lidar"}),
        ("none", set()),
    ]:
        w = CrowdWorld(CrowdConfig(n_humans=5, layout="site", robot_obstacle_view=view), 2)
        w.reset(torch.tensor([1, 2]))
        obs = w.robot_observation()
        vehicles = {"equipment", "equipment_mask"}  # the site's moving equipment
        assert set(obs) == {"robot_state", "workers", "worker_mask", *vehicles, *keys}
        if "lidar" in keys:
            assert obs["lidar"].shape == (2, 16) and bool((obs["lidar"] <= 4.0).all())


def test_driving_into_a_wall_ends_the_episode_as_an_obstacle_collision():
    world = corridor_world()
    # env 0 beside the west wall (its face at x = -1.25, south of the bays) heading into
    # it, env 1 down the middle
    world.robot_position[:] = torch.tensor([[-0.8, -4.8], [0.0, 0.0]])
    result = world.step(torch.tensor([[-1.0, 0.0], [0.0, 1.0]]))
    info, episode = result.info, result.episode
    assert info["collision"].tolist() == [True, False]
    assert info["collision_obstacle"].tolist() == [True, False]
    assert not info["collision_worker"].any() and not info["collision_equipment"].any()
    assert result.terminated.tolist() == [True, False]
    assert float(result.reward[0]) == world.config.collision_penalty
    assert episode["collision_obstacle"][0] and episode["collision"][0]
    summary = summarize({k: v[:1] for k, v in episode.items()})
    assert summary["collision_rate_obstacle"] == 1.0 and summary["collision_rate_worker"] == 0.0
    # the closest approach along the step counts: a step through the wall, clear of it at
    # both ends (at 10 m/s, from x = 0 to x = -2.5 across the wall's -2.45 to -1.25)
    world = corridor_world(robot_v_pref=10.0)
    world.robot_position[:] = torch.tensor([[0.0, -4.8], [0.0, 0.0]])
    result = world.step(torch.tensor([[-10.0, 0.0], [0.0, 1.0]]))
    assert float(world.robot_position[0, 0]) == pytest.approx(-2.5)
    assert result.info["collision_obstacle"].tolist() == [True, False]


def test_a_timeout_takes_precedence_over_an_obstacle_collision():
    world = corridor_world()
    world.robot_position[:] = torch.tensor([[-0.8, -4.8], [0.0, 0.0]])
    world.time[:] = world.config.time_limit
    result = world.step(torch.tensor([[-1.0, 0.0], [0.0, 1.0]]))
    assert result.info["timeout"].all()
    assert not result.info["collision"].any() and not result.info["collision_obstacle"].any()


def test_the_open_world_reports_no_split_collision_but_workers():
    world = CrowdWorld(CrowdConfig(n_humans=5), 4)
    world.reset(torch.arange(4))
    result = None
    for _ in range(60):
        result = world.step(torch.zeros(4, dtype=torch.long))
        info = result.info
        assert torch.equal(info["collision_worker"], info["collision"])
        assert not info["collision_obstacle"].any() and not info["collision_equipment"].any()
    assert set(COLLISION_KEYS) <= set(result.episode)


LAYOUTS = ["corridor", "room", "site", "open"]


@pytest.mark.parametrize("policy", ["orca", "rvo2"])
def test_each_env_has_its_own_layouts_obstacles_bit_for_bit(policy):
    if policy == "rvo2":
        pytest.importorskip("pyrvo")
    config = CrowdConfig(n_humans=5, layout="corridor")
    mixed = CrowdWorld(config, 4, layouts=LAYOUTS[1:], human_policy=policy)
    for e, name in enumerate(LAYOUTS):
        mixed.reset([100 + e], [e], config=config.replace(layout=name))
    assert mixed.obstacles.names == LAYOUTS
    singles = []
    for e, name in enumerate(LAYOUTS):
        w = CrowdWorld(config.replace(layout=name), 1, human_policy=policy)
        w.reset([100 + e])
        singles.append(w)
    g = torch.Generator().manual_seed(0)
    for _ in range(25):
        action = torch.randint(81, (4,), generator=g)
        mixed.step(action)
        for e, w in enumerate(singles):
            if not bool(w.done[0]):
                w.step(action[e : e + 1])
    obs = mixed.robot_observation()
    for e, w in enumerate(singles):
        assert torch.equal(w.position[0], mixed.position[e]), LAYOUTS[e]
        assert torch.equal(w.robot_position[0], mixed.robot_position[e]), LAYOUTS[e]
        if w.obstacles is not None:
            for k, v in w.robot_observation().items():
                assert torch.equal(v[0], obs[k][e]), (LAYOUTS[e], k)
    # the open env sees no obstacle: every row masked
    assert not obs["obstacle_mask"][3].any() and not obs["obstacles"][3].any()


def test_a_reset_layout_new_to_the_world_is_added():
    config = CrowdConfig(n_humans=3, layout="corridor")
    world = CrowdWorld(config, 2)
    world.reset([1, 2])
    world.reset([3], [1], config=config.replace(layout="site"))  # grows the table
    assert world.obstacles.names == ["corridor", "site"]
    assert world.obstacles.index.tolist() == [0, 1]
    # an open world gains obstacles with a site's reset; its open env keeps its bits
    open_world, twin = (
        CrowdWorld(CrowdConfig(n_humans=3), 2),
        CrowdWorld(CrowdConfig(n_humans=3), 1),
    )
    open_world.reset([1, 2])
    twin.reset([1])
    assert open_world.obstacles is None
    open_world.reset([3], [1], config=open_world.config.replace(layout="site"))
    assert open_world.obstacles.names == ["open", "site"]
    assert "obstacles" in open_world.robot_observation()
    for _ in range(10):
        open_world.step(torch.tensor([4, 4]))
        twin.step(torch.tensor([4]))
    assert torch.equal(open_world.position[0], twin.position[0])
    with pytest.raises(ValueError, match=r"layouts\[0\]"):
        CrowdWorld(config, 2, layouts=["no-such-layout"])


def test_state_dict_keeps_each_envs_layout():
    config = CrowdConfig(n_humans=3, layout="corridor")
    world = CrowdWorld(config, 3, layouts=["room"])
    world.reset([1, 2, 3], config=config.replace(layout="room"))
    world.reset([4], [1])
    state = world.state_dict()
    assert state["obstacle_layout"].tolist() == [1, 0, 1]
    other = CrowdWorld(config, 3, layouts=["room"])
    other.load_state_dict(state)
    assert torch.equal(other.obstacles.segments, world.obstacles.segments)
    assert all(torch.equal(a, b) for a, b in zip(other.obstacles.orca, world.obstacles.orca))
    assert other.obstacles.polygons == world.obstacles.polygons
    bad = dict(state, obstacle_layout=torch.tensor([0, 5, 0]))
    with pytest.raises(ValueError, match="obstacle_layout"):
        other.load_state_dict(bad)
    assert torch.equal(other.position, world.position)  # nothing written
    # the open world's state_dict has no obstacle entry
    assert "obstacle_layout" not in CrowdWorld(CrowdConfig(n_humans=3), 1).state_dict()


def test_the_bank_plays_crowds_among_obstacles_exactly():
    """A chunk simulates its config's layout (the policy avoids that layout's obstacles),
    the layout the env takes with it: the live policy's bits. An env reset with another
    layout (a stage) misses the bank and moves live, among its own obstacles."""
    config = CrowdConfig(n_humans=5, layout="corridor")
    stage = config.replace(layout="room")
    seeds = torch.arange(10, 14)
    banked = CrowdWorld(config, 4, layouts=["room"])
    banked.prefetch(seeds)
    live = CrowdWorld(config, 4, layouts=["room"])
    for w in (banked, live):
        w.reset(seeds[:3], torch.arange(3))
        w.reset(seeds[3:], torch.tensor([3]), config=stage)
    assert banked._bank_chunk.tolist()[:3] != [-1] * 3 and int(banked._bank_chunk[3]) == -1
    for _ in range(40):
        a, b = banked.step(torch.full((4,), 7)), live.step(torch.full((4,), 7))
        assert torch.equal(a.reward, b.reward)
    assert bool((banked._bank_chunk[:3] >= 0).all())  # played from the bank throughout
    assert torch.equal(banked.position, live.position)


def _assert_same(a, b, path=""):
    """Equal values, dtypes and shapes, tensors or numpy arrays, nested in dicts."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _assert_same(a[k], b[k], f"{path}/{k}")
        return
    a, b = (x.numpy() if isinstance(x, torch.Tensor) else x for x in (a, b))
    np.testing.assert_array_equal(a, b, err_msg=path, strict=True)


@pytest.mark.parametrize("layout", ["corridor", "room", "site"])
def test_the_host_stepper_is_the_torch_step_among_obstacles_and_vehicles(layout):
    """One env on numpy views (obstacle rows, lidar, obstacle collisions, the vehicles'
    motion, zone and collisions, the workers' plans) against the torch world, through
    resets into the stages' other layouts."""
    from casn_marl.arrays import NUMPY

    config = CrowdConfig(n_humans=6, layout=layout, robot_obstacle_view="both")
    others = ["corridor", "site", "open"]
    kwargs = dict(layouts=others, human_policy="linear")  # a cheap crowd: the rules count
    host, plain = HostCrowdWorld(config, 1, **kwargs), CrowdWorld(config, 1, **kwargs)
    assert host.host_step
    g = torch.Generator().manual_seed(0)
    steps = 0
    for episode, name in enumerate([layout, *others]):
        for w in (host, plain):
            w.reset([9 + episode], config=config.replace(layout=name))
        for _ in range(40):
            action = torch.randint(0, 81, (1,), generator=g)
            a, b = host.step(action), plain.step(action)
            for k in ("reward", "worker_reward", "terminated", "truncated", "separation"):
                _assert_same(getattr(a, k), getattr(b, k), k)
            _assert_same(a.info, b.info)
            _assert_same(a.episode, b.episode)
            _assert_same(host.robot_observation(NUMPY), plain.robot_observation())
            steps += 1
            if bool(a.done[0]):
                break
        _assert_same(host.state_dict(), plain.state_dict())
    assert steps > 40


def test_the_host_stepper_takes_the_obstacles_a_reset_first_brings():
    """A world built on ``open`` gains obstacles at a reset into ``corridor``: the host's
    kept numpy state must not be the one without them."""
    from casn_marl.arrays import NUMPY

    config = CrowdConfig(n_humans=3)
    kwargs = dict(human_policy="linear")
    host, plain = HostCrowdWorld(config, 1, **kwargs), CrowdWorld(config, 1, **kwargs)
    for w in (host, plain):
        w.reset([4])
        w.step(torch.tensor([3]))
    assert host.obstacles is None and "obstacles" not in host.robot_observation(NUMPY)
    stage = config.replace(layout="corridor")
    for w in (host, plain):
        w.reset([5], config=stage)
    _assert_same(host.robot_observation(NUMPY), plain.robot_observation())
    assert "obstacles" in host.robot_observation(NUMPY)
    for _ in range(30):  # toward a wall: the obstacle collision ends it
        a, b = host.step(torch.tensor([20])), plain.step(torch.tensor([20]))
        _assert_same(a.info, b.info)
        if bool(a.done[0]):
            break
    _assert_same(host.state_dict(), plain.state_dict())


def test_the_lookahead_scores_every_candidate_with_the_worlds_own_step():
    """The SARL lookahead runs observe_robot and the obstacle collision on [B, A]."""
    config = CrowdConfig(n_humans=3, layout="corridor", robot_obstacle_view="both")
    world = CrowdWorld(config, 2)
    world.reset([5, 6])
    world.robot_position[0] = torch.tensor([-0.95, -4.8])  # beside the wall: some candidates hit it
    result = sarl_lookahead(world, SARLValueNet())
    state = world.state_dict()
    for a in (0, 13, 40, 67, 80):
        probe = CrowdWorld(config, 2)
        probe.load_state_dict(state)
        step = probe.step(torch.tensor([a, a]))
        assert torch.equal(step.reward, result.reward[:, a]), a
    assert bool((result.reward[0] == config.collision_penalty).any())


def test_a_policys_own_obstacles_override_each_envs():
    from dataclasses import replace

    from casn_marl.humans import ORCAPolicy
    from casn_marl.layouts import load_layout

    config = CrowdConfig(n_humans=10, layout="corridor")
    world = CrowdWorld(config, 3)
    world.reset([7, 8, 9])
    for _ in range(4):
        world.step(torch.zeros(3, dtype=torch.long))
    state = world.crowd_state()
    assert state.obstacles is not None and len(state.polygons) == 3
    bare = replace(state, obstacles=None, polygons=None)
    none = ORCAPolicy(config, obstacles=[])
    assert torch.equal(none(state), none(bare))
    walls = list(load_layout("corridor").polygons)
    assert torch.equal(ORCAPolicy(config)(state), ORCAPolicy(config, obstacles=walls)(bare))
