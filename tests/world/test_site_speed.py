"""The site step's accelerators keep the bits: ORCA's seen-only agents (``solve``), one
layout's obstacle set shared by every env, the order keys of the obstacle neighbours."""

from __future__ import annotations

import pytest
import torch
from test_orca_obstacles_fast import random_state

from casn_marl import CrowdConfig, CrowdWorld, orca
from casn_marl import orca_obstacle_lines as lines_module
from casn_marl.layouts import load_layout
from casn_marl.orca_obstacles import build_obstacles


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_seen_only_agents_leave_the_solved_rows_their_bits(dtype):
    g = torch.Generator().manual_seed(3)
    obst, agents = random_state(g, 24, 9, dtype, shared=False)
    kw = dict(time_step=0.25, obstacles=obst, return_info=True)
    every, info = orca.orca_velocities(*agents, **kw)
    for solve in (0, 4, 9, 20):
        some, some_info = orca.orca_velocities(*agents, solve=solve, **kw)
        s = min(solve, 9)
        assert torch.equal(some[:, :s], every[:, :s])
        assert not bool(some[:, s:].any())  # seen only: no velocity of their own
        assert torch.equal(some_info.num_neighbors, info.num_neighbors)
    for bad in (-1, True, 2.0):
        with pytest.raises(ValueError, match="solve"):
            orca.orca_velocities(*agents, solve=bad, **kw)


def test_every_env_of_one_layout_reads_one_shared_set_of_the_same_values():
    config = CrowdConfig(n_humans=5, layout="corridor")
    world = CrowdWorld(config, 3, layouts=["room"])
    world.reset(torch.arange(3))
    shared = world.crowd_state().obstacles
    assert all(t.stride(0) == 0 for t in shared)  # one row, broadcast
    assert all(torch.equal(a, b) for a, b in zip(shared, world.obstacles.orca, strict=True))
    world.reset(torch.tensor([9]), torch.tensor([1]), config=config.replace(layout="room"))
    mixed = world.crowd_state().obstacles
    assert all(t is o for t, o in zip(mixed, world.obstacles.orca, strict=True))


def test_float32_order_keys_are_the_exact_integers_of_the_digit_by_digit_keys(monkeypatch):
    """The visiting-order keys of a tree at most 15 deep come from a float32 product: the
    same integers as the digits one by one (int64)."""
    polygons = [p for name in ("site", "room") for p in load_layout(name).polygons]
    obst = build_obstacles([polygons]).expand(5)
    assert obst.path_node.shape[-1] <= lines_module._FLOAT32_DEPTH
    g = torch.Generator().manual_seed(0)
    near = torch.rand(5, 7, obst.point.shape[1], generator=g) < 0.5
    fast = lines_module._tree_order(obst, near)
    assert lines_module._tree_keys(obst)[1].dtype == torch.float32
    monkeypatch.setattr(lines_module, "_EXACT_DEPTH", 0)  # the digits one by one
    assert torch.equal(fast, lines_module._tree_order(obst, near))
