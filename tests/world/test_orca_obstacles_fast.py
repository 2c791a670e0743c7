"""The fast obstacle ORCA (casn_marl.orca_obstacle_lines, orca.orca_with_obstacles) against the
straightforward one it replaced (tests/orca_obstacles_reference.py), bit for bit, on
random layouts and states: the neighbours, the lines RVO2 pushes, and the velocities."""

from __future__ import annotations

import math

import orca_obstacles_reference as ref
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from casn_marl import orca
from casn_marl import orca_obstacle_lines as fast
from casn_marl.orca_obstacles import build_obstacles


def random_polygons(g: torch.Generator) -> list:
    """Up to a dozen polygons in a 10 m square: boxes, triangles, an L-shaped (concave)
    block and free segments, overlapping at random (so RVO2 splits edges)."""
    u = lambda *s: torch.rand(*s, generator=g).tolist()  # noqa: E731
    polys = []
    for _ in range(int(torch.randint(0, 13, (1,), generator=g))):
        kind = int(torch.randint(4, (1,), generator=g))
        x, y = (-5 + 10 * v for v in u(2))
        w, h = (0.2 + 2 * v for v in u(2))
        if kind == 0:
            polys.append([(x, y), (x + w, y), (x + w, y + h), (x, y + h)])
        elif kind == 1:
            polys.append([(x, y), (x + w, y + 0.3 * h), (x + 0.4 * w, y + h)])
        elif kind == 2:
            polys.append(
                [
                    (x, y),
                    (x + w, y),
                    (x + w, y + 0.3),
                    (x + 0.3, y + 0.3),
                    (x + 0.3, y + h),
                    (x, y + h),
                ]
            )
        else:
            a = 2 * math.pi * u(1)[0]
            polys.append([(x, y), (x + w * math.cos(a), y + w * math.sin(a))])
    return polys


def random_state(g: torch.Generator, b: int, n: int, dtype: torch.dtype, shared: bool):
    """Obstacles (one set for all envs, or one per env) and agents anywhere in the square
    (some inside obstacles, some overlapping each other, some inactive)."""
    layouts = [random_polygons(g)] if shared else [random_polygons(g) for _ in range(b)]
    obst = build_obstacles(layouts, dtype=dtype).expand(b)
    f = dict(generator=g, dtype=dtype)
    pos = torch.rand(b, n, 2, **f) * 12 - 6
    vel = torch.randn(b, n, 2, **f) * 0.7
    pref = torch.randn(b, n, 2, **f)
    radii = 0.2 + 0.3 * torch.rand(b, n, **f)
    speeds = 0.3 + 1.5 * torch.rand(b, n, **f)
    active = torch.rand(b, n, generator=g) < 0.9
    return obst, (pos, vel, pref, radii, speeds, active)


def same_bits(a: torch.Tensor, b: torch.Tensor) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype
    torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)


def pushed_in_order(lines: torch.Tensor, pushed: torch.Tensor):
    """Each row's pushed lines packed into its first slots, in order (the fast layout)."""
    order = torch.argsort((~pushed).to(torch.uint8), dim=0, stable=True)
    lines = torch.where(pushed[:, None], lines, 0.0).gather(0, order[:, None].expand(-1, 4, -1))
    k = int(pushed.sum(0).max()) if pushed.numel() else 0
    return lines[:k], pushed.gather(0, order)[:k]


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    b=st.sampled_from([1, 2, 7, 33]),
    n=st.integers(1, 12),
    dtype=st.sampled_from([torch.float32, torch.float64]),
    shared=st.booleans(),
    th_obst=st.sampled_from([5.0, 2.0, 0.5]),
    ahead=st.booleans(),
    deep=st.booleans(),
)
def test_fast_obstacle_orca_has_the_reference_bits(seed, b, n, dtype, shared, th_obst, ahead, deep):
    # Both ways to the lines (all pairs' at once, or round by round) and, as for a tree
    # too deep for the packed sort key and the matrix form of its order, the fallbacks.
    knobs = ("_LINES_AHEAD", "_PACKED_DEPTH", "_EXACT_DEPTH")
    kept = [getattr(fast, k) for k in knobs]
    fast._LINES_AHEAD = (1 << 62) if ahead else 0
    if deep:
        fast._PACKED_DEPTH = fast._EXACT_DEPTH = 0
    try:
        check_against_reference(seed, b, n, dtype, shared, th_obst)
    finally:
        for k, v in zip(knobs, kept, strict=True):
            setattr(fast, k, v)


def check_against_reference(seed, b, n, dtype, shared, th_obst):
    g = torch.Generator().manual_seed(seed)
    obst, agents = random_state(g, b, n, dtype, shared)
    pos, vel, _, radii, speeds, active = agents
    th = torch.tensor(th_obst, dtype=dtype)
    rng = th * speeds + radii
    idx, seen = fast._neighbors(obst, pos[..., 0], pos[..., 1], active, rng * rng)
    idx_ref, seen_ref = ref._neighbors(obst, pos[..., 0], pos[..., 1], active, rng * rng)
    assert torch.equal(seen, seen_ref)
    assert torch.equal(idx[seen], idx_ref[seen_ref])

    lines, pushed, num = fast.obstacle_lines(
        obst, pos, vel, radii, speeds, active, time_horizon_obst=th_obst
    )
    lines_ref, pushed_ref, num_ref = ref.obstacle_lines(
        obst, pos, vel, radii, speeds, active, time_horizon_obst=th_obst
    )
    assert torch.equal(num, num_ref)
    lines_ref, pushed_ref = pushed_in_order(lines_ref, pushed_ref)
    assert torch.equal(pushed, pushed_ref)
    same_bits(lines, lines_ref)

    args = (*agents, 0.25, 10.0, 10, 5.0, th_obst)
    for ours, theirs in zip(
        orca.orca_with_obstacles(obst, *args), ref.orca_with_obstacles(obst, *args), strict=True
    ):
        same_bits(ours, theirs)


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["site", "corridor", "room"])
def test_fast_obstacle_orca_has_the_reference_bits_on_the_shipped_layouts(layout):
    """Crowds walking a shipped layout (the states the world solves), every step."""
    from casn_marl import CrowdConfig, CrowdWorld
    from casn_marl.layouts import load_layout

    world = CrowdWorld(CrowdConfig(n_humans=10, max_humans=10, layout=layout), 16)
    world.reset(torch.arange(16) + 1000)
    obst = load_layout(layout).obstacles().expand(16)
    g = torch.Generator().manual_seed(0)
    pushed = 0
    for _ in range(12):
        w = world
        pref = torch.randn(w.position.shape, generator=g)
        args = (w.position, w.velocity, pref, w.radius + 0.01, w.v_pref, w.active)
        args = (*args, 0.25, 10.0, 10, 5.0, 5.0)
        ours = orca.orca_with_obstacles(obst, *args)
        for a, c in zip(ours, ref.orca_with_obstacles(obst, *args), strict=True):
            same_bits(a, c)
        pushed += int(ours[1].sum())
        world.step(torch.zeros(16, dtype=torch.int64))
    assert pushed > 0


def test_a_set_written_in_place_is_read_anew():
    """Per-set constants are cached; a set whose tensors are overwritten (here through
    numpy views, which leave torch's version counter alone) gives the new set's result."""
    box = [(0.5, 0.5), (1.5, 0.5), (1.5, 1.5), (0.5, 1.5)]
    a = build_obstacles([[box]])
    b = build_obstacles([[[(x - 1.7, y - 0.9) for x, y in box]]])
    assert all(ta.shape == tb.shape for ta, tb in zip(a, b, strict=True))
    g = torch.Generator().manual_seed(1)
    _, agents = random_state(g, 4, 6, torch.float32, shared=True)
    args = (*agents, 0.25, 10.0, 10, 5.0, 5.0)
    before = orca.orca_with_obstacles(a.expand(4), *args)[0]
    for ta, tb in zip(a, b, strict=True):
        ta.numpy()[...] = tb.numpy()
    after = orca.orca_with_obstacles(a.expand(4), *args)[0]
    same_bits(after, ref.orca_with_obstacles(b.expand(4), *args)[0])
    assert not torch.equal(before, after)


def empty_case(b: int, n: int):
    """A triangle and ``b`` envs of ``n`` agents, one of them 0: ``(obstacles, agents)``."""
    obst = build_obstacles([[[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]]]).expand(max(b, 1))
    if b == 0:
        obst = type(obst)(*(t[:0] for t in obst))
    z = torch.zeros(b, n, 2)
    return obst, (z, z, z, torch.full((b, n), 0.3), torch.ones(b, n), torch.ones(b, n, dtype=bool))


@pytest.mark.parametrize(("b", "n"), [(0, 3), (2, 0)])
def test_no_agents_no_lines(b, n):
    obst, args = empty_case(b, n)
    lines, pushed, num = fast.obstacle_lines(obst, *args[:2], *args[3:], time_horizon_obst=5.0)
    assert lines.shape == (0, 4, 0) and pushed.shape == (0, 0) and num.shape == (b, n)
    out = orca.orca_with_obstacles(obst, *args, 0.25, 10.0, 10, 5.0, 5.0)[0]
    assert out.shape == (b, n, 2)
