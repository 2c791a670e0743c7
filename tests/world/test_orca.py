"""casn_marl.orca against RVO2 itself (the pyrvo binding of snape/RVO2)."""

from __future__ import annotations

import os

import pytest
import torch

from casn_marl import orca
from casn_marl.orca import orca_velocities

pyrvo = pytest.importorskip("pyrvo")

TIME_STEP = 0.25


# --------------------------------------------------------------------------------------
# reference and state generators
# --------------------------------------------------------------------------------------


def rvo2_velocities(
    positions,
    velocities,
    pref_velocities,
    radii,
    max_speeds,
    active,
    *,
    time_step=TIME_STEP,
    neighbor_dist=10.0,
    max_neighbors=10,
    time_horizon=5.0,
):
    """One RVO2 ``doStep`` per state; only the active agents exist (in index order).

    A fresh simulator per state: pyrvo 0.4.3's ``clear_agents`` leaves its k-d tree holding
    the deleted agents (RVO2's ``KdTree::buildAgentTree`` only appends), so a reused
    simulator sees stale neighbours.

    Returns ``([B, N, 2] float32 new velocities (0 for inactive), [B, N] neighbour counts)``.
    """
    b, n, _ = positions.shape
    out = torch.zeros(b, n, 2)
    counts = torch.zeros(b, n, dtype=torch.long)
    pos, vel, pref = (
        t.detach().cpu().double().tolist() for t in (positions, velocities, pref_velocities)
    )
    rad, speed = radii.detach().cpu().double().tolist(), max_speeds.detach().cpu().double().tolist()
    act = active.detach().cpu().tolist()
    for s in range(b):
        sim = pyrvo.RVOSimulator(
            time_step, neighbor_dist, max_neighbors, time_horizon, 5.0, 0.3, 1.0
        )
        slots = [i for i in range(n) if act[s][i]]
        for i in slots:
            k = sim.add_agent(
                pos[s][i],
                neighbor_dist,
                max_neighbors,
                time_horizon,
                5.0,
                rad[s][i],
                speed[s][i],
                vel[s][i],
            )
            sim.set_agent_pref_velocity(k, pref[s][i])
        sim.do_step()
        for k, i in enumerate(slots):
            out[s, i] = torch.tensor(sim.get_agent_velocity(k).to_tuple())
            counts[s, i] = sim.get_agent_num_agent_neighbors(k)
    return out, counts


def random_states(b, n, *, box, seed, overlap=False, max_speed=(1.0, 1.5)):
    """``b`` crowded float32 states of ``n`` agents in a ``box``-metre square.

    Radii 0.3-0.5 m plus CrowdNav's 0.01, speeds up to 1-1.5 m/s, random current
    velocities and preferred velocities towards random goals. Unless ``overlap``, agents are
    resampled (vectorised rejection) until no two discs overlap.
    """
    g = torch.Generator().manual_seed(seed)
    radii = 0.3 + 0.2 * torch.rand(b, n, generator=g) + 0.01
    pos = torch.rand(b, n, 2, generator=g) * box
    if not overlap:  # place agent i where it clears agents 0..i-1, state by state
        for i in range(1, n):
            for _ in range(10_000):
                gap = (
                    (pos[:, :i] - pos[:, i : i + 1]).norm(dim=-1)
                    - radii[:, :i]
                    - radii[:, i : i + 1]
                )
                clash = (gap <= 0.0).any(-1)
                if not clash.any():
                    break
                fresh = torch.rand(b, 2, generator=g) * box
                pos[:, i] = torch.where(clash[:, None], fresh, pos[:, i])
            else:
                raise RuntimeError("box too small for non-overlapping states")
    lo, hi = max_speed
    speeds = lo + (hi - lo) * torch.rand(b, n, generator=g)
    vel = (torch.rand(b, n, 2, generator=g) * 2 - 1) * speeds[..., None]
    goal = torch.rand(b, n, 2, generator=g) * box
    to_goal = goal - pos
    dist = to_goal.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    pref = to_goal / dist * torch.clamp(dist, max=1.0) * speeds[..., None]
    active = torch.ones(b, n, dtype=torch.bool)
    return pos, vel, pref, radii, speeds, active


def overlapping(pos, radii):
    """``[B]`` bool: some two agents' discs overlap."""
    n = pos.shape[1]
    gap = (pos[:, :, None] - pos[:, None]).norm(dim=-1) - radii[:, :, None] - radii[:, None]
    return ((gap <= 0.0) & ~torch.eye(n, dtype=torch.bool)).flatten(1).any(-1)


# (N, box side in metres, number of states): dense, 12-25% of the box covered by discs.
DENSE = [
    (5, 2.6, 250),
    (6, 2.8, 250),
    (7, 3.0, 250),
    (8, 3.2, 250),
    (9, 3.4, 250),
    (10, 3.6, 250),
    (11, 3.8, 250),
    (12, 4.0, 250),
]


# --------------------------------------------------------------------------------------
# agreement with RVO2
# --------------------------------------------------------------------------------------


def test_matches_rvo2_on_dense_random_states():
    states = lp3_states = 0
    worst = 0.0
    exact = agents = 0
    for n, box, b in DENSE:
        s = random_states(b, n, box=box, seed=100 + n)
        assert not overlapping(s[0], s[3]).any()
        out, info = orca_velocities(*s, time_step=TIME_STEP, return_info=True)
        ref, counts = rvo2_velocities(*s)
        diff = (out - ref).abs().amax(-1)
        worst = max(worst, float(diff.max()))
        exact += int((diff == 0).sum())
        agents += diff.numel()
        states += b
        lp3_states += int(info.needed_lp3.any(-1).sum())
        assert torch.equal(info.num_neighbors, counts)
        assert torch.isfinite(out).all()
    print(
        f"\n{states} states, {lp3_states / states:.1%} with an agent in linearProgram3, "
        f"max |dv| {worst:.3g}, {exact / agents:.2%} of agents bitwise equal"
    )
    assert states >= 2000
    assert worst <= 1e-4
    # The infeasible case (linearProgram3) must be exercised, not just present.
    assert lp3_states >= states / 5


def test_orca_lines_match_rvo2():
    """The half-planes themselves, in RVO2's order, before any linear program."""
    pos, vel, pref, radii, speeds, active = random_states(60, 7, box=3.0, seed=7)
    m, k = 60 * 7, 6
    lines, valid, *_ = orca._dense_eager(
        pos, vel, pref, radii, speeds, active, k, 100.0, 0.2, 1.0 / TIME_STEP
    )
    for s in range(60):
        sim = pyrvo.RVOSimulator(TIME_STEP, 10.0, 10, 5.0, 5.0, 0.3, 1.0)
        for i in range(7):
            sim.add_agent(
                pos[s, i].tolist(),
                10.0,
                10,
                5.0,
                5.0,
                float(radii[s, i]),
                float(speeds[s, i]),
                vel[s, i].tolist(),
            )
            sim.set_agent_pref_velocity(i, pref[s, i].tolist())
        sim.do_step()
        for i in range(7):
            row = s * 7 + i
            assert sim.get_agent_num_orca_lines(i) == int(valid[:, row].sum()) == k
            for slot in range(k):
                (dx, dy), (qx, qy) = sim.get_agent_orca_line(i, slot)
                ours = lines[slot, :, row].tolist()
                assert ours == pytest.approx([dx, dy, qx, qy], abs=1e-6), (s, i, slot)
    assert m == lines.shape[-1]


def test_overlapping_and_coincident_agents_stay_finite():
    pos, vel, pref, radii, speeds, active = random_states(400, 8, box=2.5, seed=3, overlap=True)
    # Exact coincidences: same position (half with the same velocity), and a triple.
    pos[:100, 1] = pos[:100, 0]
    vel[:50, 1] = vel[:50, 0]
    pos[100:200, 3] = pos[100:200, 2]
    pos[100:200, 4] = pos[100:200, 2]
    vel[100:150, 3] = vel[100:150, 2]
    pos[200:210] = 1.0  # everyone on one point
    vel[205:210] = 0.5  # ... with one velocity
    s = (pos, vel, pref, radii, speeds, active)
    assert overlapping(pos, radii).float().mean() > 0.9
    out = orca_velocities(*s, time_step=TIME_STEP)
    assert torch.isfinite(out).all()
    ref, _ = rvo2_velocities(*s)
    close = ((out - ref).abs().amax(-1) <= 1e-3).float().mean()
    print(
        f"\noverlapping states: {close:.2%} of agents within 1e-3 of RVO2 "
        f"(RVO2 finite: {bool(torch.isfinite(ref).all())})"
    )
    assert close >= 0.95


def test_inactive_slots_neither_act_nor_are_seen():
    pos, vel, pref, radii, speeds, _ = random_states(80, 10, box=3.6, seed=11)
    active = torch.ones(80, 10, dtype=torch.bool)
    active[::2, 5:] = False  # 5 active in even states, 10 in odd ones
    g = torch.Generator().manual_seed(0)
    active[1::4] = torch.rand(20, 10, generator=g) < 0.6  # and some random masks
    # Inactive slots hold junk placed right on the active agents: it must not matter.
    junk = ~active
    pos = torch.where(junk[..., None], pos.roll(1, dims=1), pos)
    vel = torch.where(junk[..., None], torch.full_like(vel, 3.0), vel)
    out, info = orca_velocities(
        pos, vel, pref, radii, speeds, active, time_step=TIME_STEP, return_info=True
    )
    ref, counts = rvo2_velocities(pos, vel, pref, radii, speeds, active)
    assert (out[junk] == 0).all()
    assert (info.num_neighbors[junk] == 0).all()
    assert torch.equal(info.num_neighbors, counts)
    assert (out - ref).abs().max() <= 1e-4


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(max_neighbors=3),
        dict(max_neighbors=1),
        dict(max_neighbors=0),
        dict(neighbor_dist=1.5),
        dict(neighbor_dist=1.5, max_neighbors=2),
        dict(time_horizon=2.0),
        dict(max_neighbors=20),
    ],
    ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()),
)
def test_neighbor_truncation_and_cutoff(kwargs):
    s = random_states(150, 8, box=3.4, seed=5)
    out, info = orca_velocities(*s, time_step=TIME_STEP, return_info=True, **kwargs)
    ref, counts = rvo2_velocities(*s, **kwargs)
    assert torch.equal(info.num_neighbors, counts)
    if "max_neighbors" in kwargs:
        assert int(info.num_neighbors.max()) <= kwargs["max_neighbors"]
    if "neighbor_dist" in kwargs:
        assert int(info.num_neighbors.min()) < 7  # the cut-off really removes neighbours
    assert (out - ref).abs().max() <= 1e-4


def test_exactly_tied_distances_keep_rvo2_order():
    # Agents on an integer lattice: many neighbour distances are exactly equal, and RVO2
    # (one k-d tree leaf for N <= 10) keeps tied neighbours in index order.
    g = torch.Generator().manual_seed(4)
    b, n = 200, 9
    cells = torch.stack([torch.randperm(16, generator=g)[:n] for _ in range(b)])
    pos = torch.stack((cells % 4, cells // 4), -1).float() * 0.8
    radii = torch.full((b, n), 0.31)
    speeds = torch.ones(b, n)
    vel = torch.rand(b, n, 2, generator=g) * 2 - 1
    pref = torch.rand(b, n, 2, generator=g) * 2 - 1
    active = torch.ones(b, n, dtype=torch.bool)
    for max_neighbors in (10, 3):
        out = orca_velocities(
            pos, vel, pref, radii, speeds, active, time_step=TIME_STEP, max_neighbors=max_neighbors
        )
        ref, _ = rvo2_velocities(pos, vel, pref, radii, speeds, active, max_neighbors=max_neighbors)
        assert (out - ref).abs().max() <= 1e-4
    s = [pos, vel, pref, radii, speeds, active]
    assert torch.equal(
        orca._orca(*s, TIME_STEP, 10.0, 3, 5.0, False, "rowwise"),
        orca._orca(*s, TIME_STEP, 10.0, 3, 5.0, False, "eager"),
    )


def test_more_agents_than_a_kd_tree_leaf():
    # N > 10: RVO2 builds a real k-d tree; with random positions there are no exact ties.
    s = random_states(40, 16, box=5.0, seed=9)
    out = orca_velocities(*s, time_step=TIME_STEP)
    ref, _ = rvo2_velocities(*s)
    assert (out - ref).abs().max() <= 1e-4


def test_degenerate_sizes_and_speeds():
    # One agent, zero preferred velocity, zero max speed.
    s = random_states(30, 6, box=3.0, seed=2)
    s[2][:10] = 0.0
    s[4][10:20] = 0.0
    out = orca_velocities(*s, time_step=TIME_STEP)
    ref, _ = rvo2_velocities(*s)
    assert (out - ref).abs().max() <= 1e-4
    one = random_states(5, 1, box=3.0, seed=2)
    out = orca_velocities(*one, time_step=TIME_STEP)
    pref, speed = one[2], one[4]
    capped = pref * torch.clamp(speed / pref.norm(dim=-1).clamp_min(1e-12), max=1.0)[..., None]
    assert torch.allclose(out, capped, atol=1e-6)
    empty = [t[:, :0] for t in one]
    assert orca_velocities(*empty, time_step=TIME_STEP).shape == (5, 0, 2)


def test_float64_matches_float32():
    s = random_states(600, 8, box=3.2, seed=21)
    out32, info32 = orca_velocities(*s, time_step=TIME_STEP, return_info=True)
    s64 = [t.double() if t.is_floating_point() else t for t in s]
    out64, info64 = orca_velocities(*s64, time_step=TIME_STEP, return_info=True)
    assert out64.dtype == torch.float64
    diff = (out64 - out32.double()).abs().amax(-1)
    lp3 = info32.needed_lp3 | info64.needed_lp3
    # Outside linearProgram3 the two agree to 1e-4. linearProgram3 is ill-conditioned: it
    # intersects nearly parallel lines (|det| just above RVO_EPSILON), where float32
    # cancellation moves RVO2's own answer (which the float32 path reproduces bit for bit)
    # by up to ~1e-2 m/s in rare rows, even slightly past max speed. Bound those loosely.
    assert diff[~lp3].max() <= 1e-4
    assert (diff <= 1e-4).float().mean() >= 0.99
    assert diff.max() <= 0.1


def test_rowwise_formulation_matches_rvo2():
    """The torch.compile path's algorithm, run eagerly (no compilation needed)."""
    for n, box, seed, overlap in [(6, 2.8, 31, False), (10, 3.6, 32, False), (7, 2.5, 33, True)]:
        s = list(random_states(120, n, box=box, seed=seed, overlap=overlap))
        s[5][::3, n // 2 :] = False
        args = (TIME_STEP, 10.0, 10, 5.0, True)
        out, info = orca._orca(*s, *args, "rowwise")
        eager, info_e = orca._orca(*s, *args, "eager")
        assert torch.equal(out, eager)
        assert all(torch.equal(a, b) for a, b in zip(info, info_e, strict=True))
        ref, _ = rvo2_velocities(*s)
        assert (out - ref).abs().max() <= (1e-3 if overlap else 1e-4)


@pytest.mark.skipif(
    not os.environ.get("CASN_TEST_COMPILE"), reason="compiles for minutes; set CASN_TEST_COMPILE=1"
)
def test_compiled_matches_eager():
    s = random_states(300, 10, box=3.6, seed=41)
    out = orca_velocities(*s, time_step=TIME_STEP, compile=True)
    assert torch.equal(out, orca_velocities(*s, time_step=TIME_STEP))
    ref, _ = rvo2_velocities(*s)
    assert (out - ref).abs().max() <= 1e-4


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    s = random_states(500, 10, box=3.6, seed=51)
    out = orca_velocities(*s, time_step=TIME_STEP)
    cuda = orca_velocities(*(t.cuda() for t in s), time_step=TIME_STEP)
    assert cuda.device.type == "cuda"
    assert (cuda.cpu() - out).abs().max() <= 1e-4
    ref, _ = rvo2_velocities(*s)
    assert (cuda.cpu() - ref).abs().max() <= 1e-4


# --------------------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------------------


def _valid_inputs(b=4, n=10):
    return dict(
        positions=torch.zeros(b, n, 2),
        velocities=torch.zeros(b, n, 2),
        pref_velocities=torch.zeros(b, n, 2),
        radii=torch.full((b, n), 0.3),
        max_speeds=torch.ones(b, n),
        active=torch.ones(b, n, dtype=torch.bool),
    )


@pytest.mark.parametrize(
    "name, value, message",
    [
        ("radii", torch.zeros(4, 9), "radii: expected shape [4, 10], got [4, 9]"),
        ("velocities", torch.zeros(4, 10), "velocities: expected shape [4, 10, 2], got [4, 10]"),
        (
            "pref_velocities",
            torch.zeros(3, 10, 2),
            "pref_velocities: expected shape [4, 10, 2], got [3, 10, 2]",
        ),
        ("max_speeds", torch.zeros(4, 10, 1), "max_speeds: expected shape [4, 10], got [4, 10, 1]"),
        (
            "active",
            torch.ones(4, 11, dtype=torch.bool),
            "active: expected shape [4, 10], got [4, 11]",
        ),
        ("positions", torch.zeros(4, 10, 3), "positions: expected shape [B, N, 2], got [4, 10, 3]"),
        ("positions", torch.zeros(10, 2), "positions: expected shape [B, N, 2], got [10, 2]"),
        ("radii", torch.zeros(4, 10, dtype=torch.float64), "radii: expected dtype torch.float32"),
        ("active", torch.ones(4, 10), "active: expected dtype torch.bool"),
        ("positions", torch.zeros(4, 10, 2, dtype=torch.int64), "positions: expected dtype"),
        ("radii", torch.zeros(4, 10, device="meta"), "radii: expected device cpu"),
        ("velocities", [[0.0, 0.0]], "velocities: expected a torch.Tensor"),
    ],
)
def test_bad_tensors_name_argument_and_shapes(name, value, message):
    inputs = _valid_inputs()
    inputs[name] = value
    with pytest.raises(ValueError) as err:
        orca_velocities(**inputs, time_step=TIME_STEP)
    assert message in str(err.value)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(time_step=0.0), "time_step"),
        (dict(time_step=-1.0), "time_step"),
        (dict(time_step=float("nan")), "time_step"),
        (dict(time_horizon=0.0), "time_horizon"),
        (dict(neighbor_dist=-2.0), "neighbor_dist"),
        (dict(neighbor_dist=0.0), "neighbor_dist"),
        (dict(max_neighbors=-1), "max_neighbors"),
        (dict(max_neighbors=2.5), "max_neighbors"),
    ],
)
def test_bad_parameters_name_argument(kwargs, name):
    kwargs = {"time_step": TIME_STEP, **kwargs}
    with pytest.raises(ValueError, match=name):
        orca_velocities(**_valid_inputs(), **kwargs)
