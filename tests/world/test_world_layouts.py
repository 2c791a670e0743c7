"""The world on a layout: CrowdConfig(layout=...) places the crowd and the ORCA humans
avoid the obstacles; "open" is today's world."""

from __future__ import annotations

import pytest
import torch
from site_helpers import obstacle_gap, whole_episodes

from casn_marl import CrowdConfig, CrowdWorld
from casn_marl.humans import ORCAPolicy, make_human_policy
from casn_marl.layouts import DATA_DIR, load_layout


def episodes(layout, policy, steps=110, visible=False):
    """Three whole episodes (the robot stands still to the timeout): positions ``[T, B,
    N, 2]`` and the world."""
    config = CrowdConfig(n_humans=[6, 10], layout=layout, humans_see_robot=visible)
    world = CrowdWorld(config, 3, human_policy=make_human_policy(policy, config))
    return whole_episodes(world, torch.tensor([500, 501, 502]), steps), world


def test_open_is_the_default_and_todays_world_bit_for_bit():
    assert CrowdConfig().layout == "open"
    worlds = [CrowdWorld(CrowdConfig(n_humans=6, **kw), 3) for kw in ({}, {"layout": "open"})]
    for w in worlds:
        w.reset(torch.tensor([8, 9, 10]))
        for _ in range(8):
            w.step(torch.tensor([3, 40, 80]))
    assert torch.equal(worlds[0].position, worlds[1].position)
    assert torch.equal(worlds[0].robot_position, worlds[1].robot_position)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["corridor", "room", "site"])
def test_orca_and_rvo2_agree_over_whole_episodes_on_every_shipped_layout(name):
    pytest.importorskip("pyrvo")
    ours, world = episodes(name, "orca")
    ref, _ = episodes(name, "rvo2")
    assert ours.shape == ref.shape and ours.shape[0] > 60 and bool(world.done.all())
    worst = float((ours - ref).abs().amax())
    print(f"\n{name}: {ours.shape[0] - 1} steps, max |dx| orca vs rvo2 {worst:.3g} m")
    assert worst <= 1e-4
    # The workers keep out of the obstacles all along (ORCA's hard obstacle lines).
    polygons = load_layout(name).polygons
    act = world.active[None].expand(ours.shape[0], -1, -1)
    radius = world.radius[None].expand_as(act)
    gap = obstacle_gap(polygons, ours[act], radius[act])
    assert float(gap.min()) > -0.02


def test_a_layout_places_the_robot_and_the_workers_in_its_regions():
    config = CrowdConfig(n_humans=10, layout="site")
    world = CrowdWorld(config, 4)
    world.reset(torch.arange(4))
    layout = load_layout("site")
    start = layout.robot_start[0].params
    x, y = world.robot_position.unbind(-1)
    assert ((x >= start[0]) & (x <= start[2]) & (y >= start[1]) & (y <= start[3])).all()
    assert world.robot_position.unique(dim=0).shape[0] == 4  # by seed
    gap = obstacle_gap(layout.polygons, world.position[world.active], world.radius[world.active])
    assert float(gap.min()) > 0
    # The same seeds give the same episode starts in a new world.
    twin = CrowdWorld(config, 4)
    twin.reset(torch.arange(4))
    assert torch.equal(twin.position, world.position)
    assert torch.equal(twin.robot_goal, world.robot_goal)


def test_the_config_names_a_bad_layout(tmp_path):
    with pytest.raises(ValueError, match="'warehouse' is neither a shipped layout"):
        CrowdConfig(layout="warehouse")
    with pytest.raises(ValueError, match="layout: expected a layout name or a TOML path"):
        CrowdConfig(layout=3)
    bad = tmp_path / "bad.toml"
    bad.write_text("[[obstacle]]\nvertices = [[0, 0]]\n")
    with pytest.raises(ValueError, match=r"bad\.toml: obstacle\[0\]\.vertices"):
        CrowdConfig(layout=bad)
    assert CrowdConfig(layout=DATA_DIR / "layouts" / "room.toml").layout.endswith("room.toml")


def test_a_policys_own_obstacles_win_over_the_layouts():
    config = CrowdConfig(layout="corridor")
    assert ORCAPolicy(config).obstacle_set(torch.float32, "cpu", config) is not None
    none = ORCAPolicy(config, obstacles=[])
    assert none.obstacle_set(torch.float32, "cpu", config) is None
    with pytest.raises(ValueError, match="compile: the compiled ORCA has no obstacles"):
        ORCAPolicy(config, compile=True)
