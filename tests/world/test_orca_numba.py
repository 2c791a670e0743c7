"""The numba kernel of the obstacle ORCA (casn_marl.orca_numba) against the torch one that
defines it, bit for bit: the obstacle lines RVO2 pushes, both linear programs, whole
velocities, and whole episodes of the world on every shipped layout."""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from site_helpers import same_episodes_side_by_side
from test_orca_obstacles_fast import empty_case, random_state, same_bits

from casn_marl import orca, orca_numba
from casn_marl import orca_obstacle_lines as torch_lines
from casn_marl.humans import ORCAPolicy
from casn_marl.orca_obstacles import build_obstacles

pytestmark = pytest.mark.skipif(not orca_numba.available(), reason="numba is not installed")


def both_kernels(obst, agents, th_obst=5.0, solve=None):
    args = (*agents, 0.25, 10.0, 10, 5.0, th_obst, solve)
    return [orca.orca_with_obstacles(obst, *args, kernel=k) for k in ("torch", "numba")]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    b=st.sampled_from([1, 2, 7, 33]),
    n=st.integers(1, 12),
    shared=st.booleans(),
    th_obst=st.sampled_from([5.0, 2.0, 0.5]),
)
def test_the_kernel_has_the_torch_bits(seed, b, n, shared, th_obst):
    # Random polygons (split edges, concave vertices, free segments) and agents anywhere:
    # inside obstacles, overlapping each other (linearProgram3), inactive.
    g = torch.Generator().manual_seed(seed)
    obst, agents = random_state(g, b, n, torch.float32, shared)
    pos, vel, _, radii, speeds, active = agents
    ours = orca_numba.obstacle_lines(
        obst, pos, vel, radii, speeds, active, time_horizon_obst=th_obst
    )
    theirs = torch_lines.obstacle_lines(
        obst, pos, vel, radii, speeds, active, time_horizon_obst=th_obst
    )
    for a, c in zip(ours, theirs, strict=True):
        same_bits(a, c)
    for a, c in zip(*both_kernels(obst, agents, th_obst), strict=True):
        same_bits(a, c)


def test_the_programs_are_exercised_and_agree_where_infeasible():
    """Dense, overlapping crowds among many polygons: most rows need linearProgram3."""
    g = torch.Generator().manual_seed(5)
    needed = pushed = 0
    for _ in range(6):
        obst, agents = random_state(g, 16, 12, torch.float32, shared=False)
        agents = (agents[0] * 0.3, *agents[1:])  # 12 agents in a 3.6 m square
        slow, fast = both_kernels(obst, agents)
        for a, c in zip(slow, fast, strict=True):
            same_bits(a, c)
        needed += int(fast[2].sum())
        pushed += int(fast[1].sum())
    assert needed > 100 and pushed > 100


def test_seen_only_agents_and_corner_ties():
    """``solve``: the agents past the first ``s`` are only seen. Agents off a box's corner
    see its two edges at one distance: the kd-tree's order breaks the tie."""
    box = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    obst = build_obstacles([[box, [(3.0, -1.0), (3.0, 2.0)]]]).expand(4)
    pos = torch.tensor([[-0.5, -0.5], [1.5, 1.5], [-0.5, 1.5], [1.5, -0.5]])
    pos = (
        pos[:, None].expand(4, 3, 2)
        + torch.tensor([0.0, 0.9])[None, None] * torch.arange(3)[None, :, None]
    )
    agents = (
        pos.contiguous(),
        torch.zeros(4, 3, 2),
        torch.ones(4, 3, 2) * torch.tensor([1.0, -0.4]),
        torch.full((4, 3), 0.3),
        torch.ones(4, 3),
        torch.ones(4, 3, dtype=torch.bool),
    )
    for solve in (None, 2):
        slow, fast = both_kernels(obst, agents, solve=solve)
        for a, c in zip(slow, fast, strict=True):
            same_bits(a, c)
        # Without the info, the kernel skips the seen-only rows: the same velocities.
        velocities = [
            orca.orca_velocities(*agents, time_step=0.25, obstacles=obst, solve=solve, kernel=k)
            for k in ("torch", "numba")
        ]
        same_bits(*velocities)
        same_bits(velocities[0], slow[0])
    assert (fast[1] >= 2).any()


def test_tied_edges_go_in_the_kd_trees_visiting_order():
    """The kernel's tie-break between two edges is the torch order's, on random sets."""
    g = torch.Generator().manual_seed(8)
    differs = 0
    for _ in range(10):
        obst, agents = random_state(g, 3, 6, torch.float32, shared=False)
        pos = agents[0]
        left = torch_lines._edge_table(obst)[1][:4]  # the planes p1x, p1y, p2x, p2y
        p1x, p1y, p2x, p2y = left
        agent_left = (pos[..., 1:] - p1y) * (p2x - p1x) - (pos[..., :1] - p1x) * (p2y - p1y)
        order = torch_lines._tree_order(obst, agent_left >= 0.0)  # [B, N, V]
        node, side = obst.path_node.numpy(), obst.path_side.numpy()
        for b in range(3):
            edges = obst.valid[b].nonzero().flatten().tolist()  # the tree's (padding is not)
            for i in range(6):
                keys = order[b, i].tolist()
                for e1 in edges:
                    for e2 in edges:
                        if e1 != e2:
                            before = orca_numba._tree_before(
                                node, side, b, e1, e2, agent_left[b, i].numpy()
                            )
                            assert before == (keys[e1] < keys[e2]), (b, i, e1, e2)
                differs += keys != sorted(keys)
    assert differs > 0  # the visiting order is not the edges' order


@pytest.mark.parametrize(("b", "n"), [(0, 3), (2, 0)])
def test_no_agents_no_lines(b, n):
    obst, agents = empty_case(b, n)
    pos, vel, _, radii, speeds, active = agents
    lines, pushed, num = orca_numba.obstacle_lines(
        obst, pos, vel, radii, speeds, active, time_horizon_obst=5.0
    )
    assert lines.shape == (0, 4, 0) and pushed.shape == (0, 0) and num.shape == (b, n)
    for a, c in zip(*both_kernels(obst, agents), strict=True):
        same_bits(a, c)


def test_a_bad_kernel_is_named():
    z = torch.zeros(1, 2, 2)
    args = (z, z, z, torch.full((1, 2), 0.3), torch.ones(1, 2), torch.ones(1, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"kernel: expected one of \('torch', 'numba'\)"):
        orca.orca_velocities(*args, time_step=0.25, kernel="fast")
    with pytest.raises(ValueError, match="kernel: expected one of"):
        ORCAPolicy(kernel="c++")
    with pytest.raises(ValueError, match='kernel: "numba" runs on the CPU, got device cuda'):
        orca.check_kernel("numba", "cuda")
    with pytest.raises(ValueError, match='kernel: "numba" computes in float32, got torch.float64'):
        orca.orca_velocities(
            *(a.double() if a.is_floating_point() else a for a in args),
            time_step=0.25,
            kernel="numba",
        )


# --------------------------------------------------------------------------------------
# in the world
# --------------------------------------------------------------------------------------


def test_the_views_world_takes_the_kernel_and_a_given_policy_keeps_its_own():
    from casn_marl import CrowdConfig, CrowdWorld
    from casn_marl.world import HostCrowdWorld

    cfg = CrowdConfig(layout="corridor")
    assert CrowdWorld(cfg, 2).human_policy.kernel == "torch"  # the plain world: the rules
    assert HostCrowdWorld(cfg, 2).human_policy.kernel == "numba"
    assert HostCrowdWorld(cfg, 2, dtype=torch.float64).human_policy.kernel == "torch"
    given = ORCAPolicy(cfg)
    assert HostCrowdWorld(cfg, 2, human_policy=given).human_policy.kernel == "torch"


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["corridor", "room", "site"])
def test_whole_episodes_are_the_same_on_either_kernel(layout):
    """``CASNEnv`` on the kernel against ``CASNEnv`` on torch, with resets, 90 steps."""
    from casn_marl.torchrl import CASNEnv

    envs = []
    for kernel in ("numba", "torch"):
        env = CASNEnv(48, n_humans=10, max_humans=10, seed=3, layout=layout)
        env.world.human_policy.kernel = kernel
        envs.append(env)
    fields = ("position", "velocity", "robot_position", "time", "done", "seed")
    assert same_episodes_side_by_side(envs, 90, fields) > 0.25  # many new episodes


def test_evaluation_plays_the_same_episodes_on_the_kernel():
    """``evaluate`` builds the views' world (the kernel); a given ORCAPolicy keeps torch."""
    from casn_marl import CrowdConfig
    from casn_marl.evaluation import EvalResult, evaluate_policy

    runs: list[EvalResult] = []
    for workers in ("orca", ORCAPolicy(CrowdConfig(layout="corridor"))):
        evaluate_policy("orca", 10, 24, layout="corridor", human_policy=workers, result=runs)
    fast, slow = runs
    assert fast.summary == slow.summary
    for key, value in slow.episodes.items():
        assert torch.equal(fast.episodes[key], value), key
    assert float(fast.summary["success_rate"]) < 1.0  # the ORCA robot meets the crowd
