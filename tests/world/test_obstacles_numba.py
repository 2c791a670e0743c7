"""The robot's obstacle geometry on the numba kernel: the torch rules' bits, in the world.

casn_marl.world.obstacles defines the separation and the obstacle rows; the kernel of
casn_marl.world.obstacles_numba must give every bit of them (signs of zero included), on
random layouts and on whole episodes of the views.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from site_helpers import same_episodes_side_by_side

from casn_marl import CrowdConfig, CrowdWorld
from casn_marl.world import HostCrowdWorld, obstacles_numba
from casn_marl.world.obstacles import Obstacles, obstacle_rows, obstacle_separation


def bits(x) -> np.ndarray:
    """The raw bits of a float32 result (so that -0.0 and 0.0 differ)."""
    return np.asarray(x).view(np.int32) if np.asarray(x).dtype == np.float32 else np.asarray(x)


def random_case(seed: int, b: int, s: int, grid: bool):
    """``b`` robots against ``s`` segments each: some masked, some of zero length, some
    robots still; ``grid`` puts every coordinate on a 0.25 m grid (ties, touching ends)."""
    g = torch.Generator().manual_seed(seed)
    u = lambda *shape: torch.rand(*shape, generator=g) * 8 - 4
    position, velocity, segments = u(b, 2), u(b, 2) / 4, u(b, s, 2, 2)
    if grid:
        position, velocity, segments = (
            torch.round(x * 4) / 4 for x in (position, velocity, segments)
        )
    segments[:, : s // 4, 1] = segments[:, : s // 4, 0]  # points
    velocity[: b // 3] = 0
    radius = torch.rand(b, generator=g) * 0.4 + 0.1
    mask = torch.rand(b, s, generator=g) < 0.8
    rot = torch.rand(b, generator=g) * 6.3 - 3.15
    return position, velocity, radius, Obstacles(segments, mask), rot


def both(position, velocity, radius, obstacles, rot, k, type_columns):
    """Separation and rows from the torch rules and from the kernel (numpy operands)."""
    c, s = rot.cos(), rot.sin()
    fast = Obstacles(obstacles.segments.numpy(), obstacles.mask.numpy(), "numba")
    assert obstacles_numba.fits(position.numpy(), fast)
    out = []
    for obst, args in ((obstacles, (position, velocity, radius, c, s)),
                       (fast, [a.numpy() for a in (position, velocity, radius, c, s)])):  # fmt: skip
        p, v, r, cc, ss = args
        sep = obstacle_separation(p, v, r, obst, 0.25)
        rows, mask = obstacle_rows(p, r, cc, ss, obst, k, type_columns)
        out.append([np.asarray(x) for x in (sep, rows, mask)])
    return out


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    b=st.sampled_from([1, 3, 64]),
    s=st.integers(1, 24),
    k=st.sampled_from([1, 8, 30]),
    grid=st.booleans(),
    type_columns=st.booleans(),
)
def test_the_kernel_has_the_torch_bits(seed, b, s, k, grid, type_columns):
    slow, fast = both(*random_case(seed, b, s, grid), k, type_columns)
    for name, x, y in zip(("separation", "rows", "mask"), slow, fast, strict=True):
        assert x.shape == y.shape and x.dtype == y.dtype, name
        np.testing.assert_array_equal(bits(x), bits(y), err_msg=name)


def test_the_cases_reach_every_branch():
    """The random cases cross segments, touch them, tie in distance and pad the rows."""
    case = random_case(0, 256, 12, True)
    (sep, rows, mask), _ = both(*case, 16, True)
    radius = case[2].numpy()[:, None]
    assert (sep == -radius).any() and ((sep < 0) & (sep != -radius)).any()  # crossing, overlap
    assert np.isinf(sep).any() and (sep > 0).any()  # masked segments, clear ones
    assert (~mask).any() and mask.any()  # padding rows after the valid ones
    distance = rows[..., 5]
    assert (distance[:, 1:] == distance[:, :-1])[mask[:, 1:]].any()  # ties kept in order


def test_other_operands_take_the_torch_rules():
    """The lookahead's ``[B, A]`` robots, float64 and autograd are not the kernel's."""
    position, velocity, radius, obst, _ = random_case(1, 4, 6, False)
    fast = Obstacles(obst.segments, obst.mask, "numba")
    assert obstacles_numba.fits(position, fast)
    assert not obstacles_numba.fits(position[:, None], fast.unsqueeze(1))
    wide = Obstacles(obst.segments.double(), obst.mask, "numba")
    assert not obstacles_numba.fits(position.double(), wide)
    assert not obstacles_numba.fits(position.requires_grad_(), fast)
    assert fast.unsqueeze(1).kernel == "numba"
    # A lookahead over 3 candidates equals each candidate's own [B] call on the kernel.
    candidates = velocity[:, None] + torch.tensor([[0.0, 0.0], [0.3, 0.0], [0.0, -0.3]])
    grid = obstacle_separation(position.detach()[:, None], candidates, radius[:, None],
                               fast.unsqueeze(1), 0.25)  # fmt: skip
    for a in range(3):
        one = obstacle_separation(position.detach(), candidates[:, a], radius, fast, 0.25)
        assert torch.equal(grid[:, a], one)


def test_which_world_computes_on_the_kernel():
    cfg = CrowdConfig(layout="corridor")
    assert CrowdWorld(cfg, 2).obstacle_kernel == "torch"  # the rules as written
    assert CrowdWorld(cfg, 2).state().obstacles.kernel == "torch"
    host = HostCrowdWorld(cfg, 2)
    assert host.obstacle_kernel == "numba" and host.state().obstacles.kernel == "numba"
    from casn_marl.arrays import NUMPY

    host.reset(torch.arange(2))
    assert host.state(NUMPY).obstacles.kernel == "numba"
    host.obstacle_kernel = "torch"  # the host state follows the switch
    assert host.state(NUMPY).obstacles.kernel == "torch"
    assert HostCrowdWorld(cfg, 2, dtype=torch.float64).obstacle_kernel == "torch"
    with pytest.raises(ValueError, match="kernel: expected one of"):
        host.obstacle_kernel = "cuda"
    with pytest.raises(ValueError, match='kernel: "numba" computes in float32, got torch.float64'):
        CrowdWorld(cfg, 2, dtype=torch.float64).obstacle_kernel = "numba"


@pytest.mark.parametrize(("layout", "b"), [("site", 32), ("corridor", 1)])
def test_whole_episodes_are_the_same_on_either_kernel(layout, b):
    """``CASNEnv`` with the geometry on the kernel against torch, resets included."""
    from casn_marl.torchrl import CASNEnv

    envs = []
    for kernel in ("numba", "torch"):
        env = CASNEnv(b, n_humans=10, max_humans=10, seed=5, layout=layout)
        env.world.obstacle_kernel = kernel
        envs.append(env)
    fields = ("robot_position", "position", "time", "seed")
    assert same_episodes_side_by_side(envs, 60, fields) > 0  # new episodes began


def test_no_rows_asked_none_given():
    position, velocity, radius, obst, rot = random_case(2, 3, 5, False)
    fast = Obstacles(obst.segments, obst.mask, "numba")
    for o in (obst, fast):
        rows, mask = obstacle_rows(position, radius, rot.cos(), rot.sin(), o, 0, True)
        assert rows.shape == (3, 0, 11) and mask.shape == (3, 0)
