"""Every fast path against its reference path: same seed, identical bits.

* :func:`~casn_marl.scenarios.sample_crowd` (all workers' first attempts drawn at once)
  against the plain sequential rejection loop below;
* the crowd bank (:mod:`casn_marl.world.bank`: trajectories simulated ahead for prefetched
  seeds) against the live policy, in the core, the PettingZoo view and ``CASNEnv``: the
  live side runs the same ORCA through a subclass, which the world never banks;
* the host step (one env stepped on numpy views, :mod:`casn_marl.world.host`) against the
  torch step (``world.host_step = False``), in the core, the PettingZoo view and
  ``CASNEnv(1)``;
* the eager ORCA's lines of every neighbour slot in one call (small batches) against its
  slot-by-slot loop (large ones).
"""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import casn_marl
from casn_marl import CrowdConfig, CrowdWorld, orca, sample_crowd
from casn_marl import scenarios as sc
from casn_marl.arrays import NUMPY, TORCH
from casn_marl.humans import ORCAPolicy, make_human_policy
from casn_marl.pettingzoo_env import ROBOT
from casn_marl.torchrl import CASNEnv
from casn_marl.world import HostCrowdWorld


def sequential_placement(config, crowd, seeds):
    """CrowdNav's retry loop as written: worker after worker, attempt after attempt (in
    rounds of 16 for speed), the first start/goal clear of the agents placed so far wins.

    Returns ``[E, N, 2]`` starts and goals.
    """
    e, n = crowd.active.shape
    dtype = crowd.radius.dtype
    side = sc._side_of(seeds, n, dtype)
    # Circle and square crossings: one layout for every slot (no static "mixed" episodes).
    kind = sc._layout(config, torch.zeros(e, dtype=torch.bool), n)
    position = torch.zeros(e, n, 2, dtype=dtype)
    goal = torch.zeros(e, n, 2, dtype=dtype)
    for env in range(e):
        starts = [torch.tensor(config.robot_start, dtype=dtype)]
        goals = [torch.tensor(config.robot_goal, dtype=dtype)]
        radii = [torch.tensor(config.robot_radius, dtype=dtype)]
        for i in range(n):
            if not crowd.active[env, i]:
                continue
            for first in range(0, sc.MAX_ATTEMPTS, 16):
                s, g = sc._candidates(
                    config, seeds[env : env + 1], torch.tensor([i]),
                    torch.arange(first, first + 16), crowd.v_pref[env : env + 1, i : i + 1],
                    side[env : env + 1, i : i + 1], crowd.static[env : env + 1, i : i + 1],
                    kind[env : env + 1, i : i + 1], dtype,
                )  # fmt: skip
                hit = None
                for a in range(16):
                    cand_s, cand_g = s[0, 0, a], g[0, 0, a]
                    other = cand_s if config.scenario == "circle_crossing" else cand_g
                    clear = all(
                        bool(
                            torch.linalg.vector_norm(cand_s - ps) >= crowd.radius[env, i] + r + 0.2
                        )
                        and bool(
                            torch.linalg.vector_norm(other - pg) >= crowd.radius[env, i] + r + 0.2
                        )
                        for ps, pg, r in zip(starts, goals, radii, strict=True)
                    )
                    if clear:
                        hit = (cand_s, cand_g)
                        break
                if hit is not None:
                    break
            position[env, i], goal[env, i] = hit
            starts.append(hit[0])
            goals.append(hit[1])
            radii.append(crowd.radius[env, i])
    return position, goal


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_humans": 10},
        {"n_humans": (5, 10)},
        {"n_humans": 10, "scenario": "square_crossing"},
        {"n_humans": 6, "randomize_attributes": True, "static_in_activity": True},
        {"n_humans": 7, "scenario": "square_crossing", "static_in_activity": True},
    ],
)
def test_vectorised_sampling_is_the_sequential_loop(kwargs):
    config = CrowdConfig(**kwargs)
    seeds = torch.arange(1000, 1040)
    crowd = sample_crowd(config, seeds)
    position, goal = sequential_placement(config, crowd, seeds)
    assert torch.equal(crowd.position, position)
    assert torch.equal(crowd.goal, goal)


def test_sampling_is_batch_independent_across_first_pass_sizes():
    # Few envs draw 32 attempts per worker at once, many envs 16: the same crowds.
    config = CrowdConfig(n_humans=10)
    seeds = torch.arange(600) * 7919
    many = sample_crowd(config, seeds)
    for part in seeds.split(50):
        few = sample_crowd(config, part)
        rows = slice(int((seeds == part[0]).nonzero()), None)
        assert torch.equal(few.position, many.position[rows][: len(part)])
        assert torch.equal(few.goal, many.goal[rows][: len(part)])


# -- the crowd bank: banked trajectories against the live policy ----------------------------
class LiveORCA(ORCAPolicy):
    """The ORCA humans, but not a built-in type: the world never banks them."""


def _pair(config, b, policy="orca"):
    live_policy = {"orca": LiveORCA(config)}.get(policy, policy)
    banked = CrowdWorld(config, b, human_policy=policy)
    live = CrowdWorld(config, b, human_policy=live_policy)
    if policy != "orca":  # a subclass of a built-in is live; so is a plain callable
        base = make_human_policy(policy, config)
        live.human_policy = make_human_policy(lambda s: base(s), config)
    return banked, live


def _play_both(banked, live, steps, seed, *, simulate=True, edit=None):
    """Step both worlds with the same random robot actions, resetting finished envs with
    the next seeds (all prefetched in ``banked``); compare every step bit for bit."""
    b = banked.batch_size
    g = torch.Generator().manual_seed(seed)
    banked.prefetch(torch.arange(seed, seed + 4 * b), simulate=simulate)
    seeds = torch.arange(seed, seed + b)
    for w in (banked, live):
        w.reset(seeds)
        if edit is not None:
            edit(w)
    used = 0
    next_seed = seed + b
    for _ in range(steps):
        used += int((banked._bank_chunk >= 0).sum())
        action = torch.randint(0, 81, (b,), generator=g)
        ra, rb = banked.step(action), live.step(action)
        for x, y in [
            (banked.position, live.position),
            (banked.velocity, live.velocity),
            (banked.robot_position, live.robot_position),
            (ra.reward, rb.reward),
            (ra.separation, rb.separation),
            (ra.done, rb.done),
        ]:
            assert torch.equal(x, y)
        done = ra.done.nonzero().squeeze(1)
        if done.numel():
            fresh = torch.arange(next_seed, next_seed + done.numel())
            next_seed += done.numel()
            for w in (banked, live):
                w.reset(fresh, done)
    return used


@pytest.mark.parametrize(
    ("kwargs", "policy"),
    [
        ({"n_humans": 10}, "orca"),
        ({"n_humans": (5, 10), "max_humans": 10}, "orca"),
        ({"n_humans": 6, "randomize_attributes": True, "static_in_activity": True}, "orca"),
        ({"n_humans": 8, "scenario": "square_crossing"}, "orca"),
        ({"n_humans": 5}, "linear"),
        ({"n_humans": 5}, "constant_velocity"),
    ],
)
def test_banked_crowds_are_the_live_ones(kwargs, policy):
    config = CrowdConfig(**kwargs)
    banked, live = _pair(config, 3, policy)
    used = _play_both(banked, live, 120, seed=1000)
    assert used > 100  # the bank served most env-steps, resets included


def test_starts_only_bank_and_edited_crowds_stay_exact():
    config = CrowdConfig(n_humans=10)
    banked, live = _pair(config, 2)
    assert _play_both(banked, live, 40, seed=7, simulate=False) == 0

    def inject(w):  # a crowd edited from outside (e.g. CrowdNav's own test crowds)
        w.position[0, 3] += 0.25

    banked, live = _pair(config, 2)
    _play_both(banked, live, 40, seed=7, edit=inject)
    assert int(banked._bank_chunk[1]) >= 0  # the untouched env stays banked


def test_bank_is_off_where_the_crowd_sees_the_robot_or_is_users():
    config = CrowdConfig(n_humans=5, humans_see_robot=True)
    banked, live = _pair(config, 2)
    assert _play_both(banked, live, 30, seed=3) == 0
    world = CrowdWorld(CrowdConfig(n_humans=5), 2, human_policy=LiveORCA())
    world.prefetch(torch.arange(4))
    world.reset(torch.arange(2))
    assert not bool((world._bank_chunk >= 0).any())
    # A policy swapped in after the prefetch is run live, not read from the bank.
    config = CrowdConfig(n_humans=5)
    banked, live = _pair(config, 2, "linear")
    banked.prefetch(torch.arange(3, 7))
    for w in (banked, live):
        w.reset(torch.arange(3, 5))
    for step in range(20):
        if step == 3:  # the bank has simulated its first block with the linear policy
            banked.human_policy = make_human_policy("constant_velocity", config)
            cv = make_human_policy("constant_velocity", config)
            live.human_policy = make_human_policy(lambda s, cv=cv: cv(s), config)
        action = torch.randint(0, 81, (2,))
        banked.step(action), live.step(action)
        assert torch.equal(banked.position, live.position)
    assert banked.bank.chunks[0].t_done > 0


def test_pettingzoo_view_equals_the_live_view_with_worker_overrides():
    fast = casn_marl.parallel_env(n_humans=10)
    slow = casn_marl.parallel_env(n_humans=10, human_policy=LiveORCA())
    rng = np.random.default_rng(0)
    for env in (fast, slow):
        env.reset(seed=500)
    steps = 0
    for step in range(250):
        action = {ROBOT: int(rng.integers(81))}
        if step % 37 == 5:  # an explicit worker action takes this episode off the bank
            action[fast.agents[1]] = np.array([0.3, -0.2], dtype=np.float32)
        a, b = fast.step(action), slow.step(action)
        for x, y in zip(a, b, strict=True):
            assert x.keys() == y.keys()
            for agent in x:
                if isinstance(x[agent], dict):
                    for k in x[agent]:
                        np.testing.assert_array_equal(x[agent][k], y[agent][k])
                else:
                    assert x[agent] == y[agent]
        steps += 1
        if not fast.agents:
            oa, ob = fast.reset(), slow.reset()
            np.testing.assert_array_equal(oa[0][ROBOT]["workers"], ob[0][ROBOT]["workers"])
    assert fast.world.bank is not None and steps == 250


@pytest.mark.parametrize(
    "kw",
    [
        dict(num_envs=4, n_humans=(5, 10), max_humans=10, seed=77),
        pytest.param(dict(num_envs=3, n_humans=6, layout="site", seed=5), marks=pytest.mark.slow),
    ],
)
def test_casn_env_rollout_equals_the_live_env(kw):
    fast, slow = CASNEnv(**kw), CASNEnv(**kw, human_policy=LiveORCA())
    torch.manual_seed(0)
    a = fast.rollout(150, break_when_any_done=False)
    torch.manual_seed(0)
    b = slow.rollout(150, break_when_any_done=False)
    assert (a == b).all()
    assert int(a["next", "done"].sum()) >= 4  # automatic resets happened
    assert fast.world.bank.chunks


# -- observations: the batched formulas against the column-by-column ones -------------------
def reference_robot_workers(rp, rg, position, velocity, radius, rr, worker_type, active, zones):
    """The robot's per-worker rows column by column (goal frame), as CrowdNav's rotate()."""
    to_goal = rg - rp
    rot = torch.atan2(to_goal[..., 1], to_goal[..., 0])
    c, s = rot.cos()[..., None], rot.sin()[..., None]
    rel = position - rp[..., None, :]
    cols = [
        rel[..., 0] * c + rel[..., 1] * s,
        rel[..., 1] * c - rel[..., 0] * s,
        velocity[..., 0] * c + velocity[..., 1] * s,
        velocity[..., 1] * c - velocity[..., 0] * s,
        radius,
        torch.linalg.vector_norm(rel, dim=-1),
        radius + rr[..., None],
    ]
    workers = torch.stack(torch.broadcast_tensors(*cols), dim=-1)
    one_hot = torch.nn.functional.one_hot(worker_type, 3).to(workers.dtype)
    extra = torch.cat([one_hot, zones[worker_type][..., None]], dim=-1)
    workers = torch.cat([workers, extra.expand(*workers.shape[:-1], 4)], dim=-1)
    mask = active.expand(workers.shape[:-1])
    return torch.where(mask[..., None], workers, torch.zeros_like(workers))


def test_robot_observation_rows_are_the_column_formula():
    world = CrowdWorld(CrowdConfig(n_humans=(5, 10), max_humans=10), 16)
    world.reset(torch.arange(16))
    for _ in range(15):
        world.step(torch.randint(0, 81, (16,)))
    w = world
    ours = w.robot_observation()["workers"]
    ref = reference_robot_workers(
        w.robot_position, w.robot_goal, w.position, w.velocity, w.radius, w.robot_radius,
        w.worker_type, w.active, w.zones,
    )  # fmt: skip
    assert torch.equal(ours, ref)
    # The lookahead's leading dims [B, A]: 81 candidate robot positions per env.
    v, heading = w.candidate_actions()
    rp = w.robot_position[:, None] + v * w.config.time_step
    state = replace(
        w.state().unsqueeze(1), robot_position=rp, robot_velocity=v, robot_heading=heading
    )
    ours = casn_marl.world.observe_robot(state, w.zones, w.config)["workers"]
    ref = reference_robot_workers(
        rp, w.robot_goal[:, None], w.position[:, None], w.velocity[:, None], w.radius[:, None],
        w.robot_radius[:, None], w.worker_type[:, None], w.active[:, None], w.zones,
    )  # fmt: skip
    assert torch.equal(ours, ref)


def test_worker_observation_cache_follows_edits():
    world = CrowdWorld(CrowdConfig(n_humans=5), 2)
    world.reset(torch.arange(2))
    first = world.worker_observation()
    world.radius[0, 1] = 0.45  # an in-place edit bumps the version: the cache is rebuilt
    again = world.worker_observation()
    assert float(again["own"][0, 1, 6]) == pytest.approx(0.45)
    assert float(again["others"][0, 0, 1, 4]) == pytest.approx(0.45)
    assert not torch.equal(first["own"], again["own"])


# -- the host step: one env on numpy views against the torch step ---------------------------
def _assert_same(x, y, path="") -> None:
    """Nested dicts / sequences of arrays, tensors and numbers: equal keys, types, dtypes,
    shapes and bits (NaN equal to NaN)."""
    if isinstance(x, dict):
        assert isinstance(y, dict) and x.keys() == y.keys(), path
        for k in x:
            _assert_same(x[k], y[k], f"{path}/{k}")
    elif isinstance(x, (tuple, list)):
        assert type(x) is type(y) and len(x) == len(y), path
        for i, (u, v) in enumerate(zip(x, y)):
            _assert_same(u, v, f"{path}[{i}]")
    else:
        assert type(x) is type(y), (path, type(x), type(y))
        if isinstance(x, torch.Tensor):
            x, y = x.numpy(), y.numpy()
        a, b = np.asarray(x), np.asarray(y)
        assert a.dtype == b.dtype and a.shape == b.shape, (path, a.dtype, b.dtype)
        np.testing.assert_array_equal(a, b, err_msg=path, strict=True)


def _play_view(host: bool, steps: int, edit_at: int | None = None, **kwargs):
    """Every output of ``steps`` PettingZoo steps (resets included) under random actions,
    with an explicit worker action every 37 steps and, at ``edit_at``, a worker moved
    from outside (in place) and the robot's position replaced by a new tensor."""
    env = casn_marl.parallel_env(**kwargs)
    env.world.host_step = host
    rng = np.random.default_rng(0)
    outputs = [env.reset(seed=500)]
    for step in range(steps):
        if env.world.config.robot_action == "continuous":
            action = {ROBOT: rng.uniform(-1.2, 1.2, 2).astype(np.float32)}
        else:
            action = {ROBOT: int(rng.integers(81))}
        if step % 37 == 5:
            action[env.agents[1]] = np.array([0.3, -0.2], dtype=np.float32)
        if step == edit_at:
            env.world.position[0, 1] += 0.05
            env.world.robot_position = env.world.robot_position + 0.01
        outputs.append(env.step(action))
        if not env.agents:
            outputs.append(env.reset())
    world = env.world
    state = {k: getattr(world, k) for k in ("robot_position", "position", "velocity", "time")}
    return outputs, state, world


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_humans": 10},
        {"n_humans": (5, 10), "max_humans": 10},
        {"n_humans": 6, "robot_action": "continuous"},
        {"n_humans": 5, "kinematics": "unicycle"},
        {"n_humans": 5, "kinematics": "unicycle", "robot_action": "continuous"},
        {
            "n_humans": 10,
            "action_frame": "world",
            "observe_worker_type": False,
            "reward": "uniform",
            "aggregation": "sum",
            "worker_goal_reward": 0.5,
        },
        {"n_humans": 5, "humans_see_robot": True},
        {"n_humans": 6, "static_in_activity": True, "randomize_attributes": True},
        {"n_humans": 5, "dtype": torch.float64, "info_dtype": torch.float32},
        {"n_humans": 5, "observation_mode": "flat"},
        # Sites (obstacles, vehicles, plans), with a cheap crowd; the obstacle ORCA once.
        {"n_humans": 6, "layout": "corridor", "human_policy": "linear"},
        {"n_humans": 5, "layout": "room", "robot_obstacle_view": "both", "human_policy": "linear"},
        {"n_humans": 10, "layout": "site", "human_policy": "linear", "dtype": torch.float64},
        {
            "n_humans": 10,
            "layout": "site",
            "human_policy": "linear",
            "robot_progress_weight": 0.1,
            "robot_progress_outside_zones": True,
        },
        pytest.param({"n_humans": 10, "layout": "site"}, marks=pytest.mark.slow),
    ],
)
def test_host_step_is_the_torch_step_in_the_pettingzoo_view(kwargs):
    host, host_state, world = _play_view(True, 160, edit_at=50, **kwargs)
    torch_, torch_state, _ = _play_view(False, 160, edit_at=50, **kwargs)
    _assert_same(host, torch_)
    _assert_same(host_state, torch_state)
    assert world.host_step and len(host) > 160  # resets happened


def test_host_step_is_the_torch_step_in_the_world():
    config = CrowdConfig(n_humans=(5, 10), max_humans=10)
    worlds = [HostCrowdWorld(config, 1), HostCrowdWorld(config, 1, dtype=torch.float64)]
    assert all(w.host_step for w in worlds)
    assert not HostCrowdWorld(config, 2).host_step  # batches step on torch
    for world in worlds:
        reference = HostCrowdWorld(config, 1, dtype=world.dtype)
        reference.host_step = False
        g = torch.Generator().manual_seed(3)
        seed = 40
        for w in (world, reference):
            w.prefetch(torch.arange(seed, seed + 20))
            w.reset(torch.tensor([seed]))
        for step in range(200):
            action = torch.randint(0, 81, (1,), generator=g)
            a, b = world.step(action), reference.step(action)
            _assert_same(
                [a.reward, a.worker_reward, a.terminated, a.truncated, a.separation, a.live],
                [b.reward, b.worker_reward, b.terminated, b.truncated, b.separation, b.live],
            )
            _assert_same(a.info, b.info)
            _assert_same(a.episode, b.episode)
            _assert_same(world.state_dict(), reference.state_dict())
            if step % 50 == 49:  # a finished env is stepped too: it stays frozen
                a, b = world.step(action), reference.step(action)
                _assert_same(a.episode, b.episode)
            if bool(a.done[0]):
                seed += 1
                for w in (world, reference):
                    w.reset(torch.tensor([seed]))


def test_host_step_sums_a_crowd_of_violations_as_torch_does():
    """aggregation="sum" over ten violated work zones: a float sum whose order sets its
    last bits (numpy's and torch's differ), so the host step must sum as torch does."""
    config = CrowdConfig(n_humans=10, aggregation="sum", reward="casn")
    worlds = [HostCrowdWorld(config, 1), HostCrowdWorld(config, 1)]
    worlds[1].host_step = False
    rewards = []
    for world in worlds:
        world.reset(torch.tensor([7]))
        # Every worker on a ring just outside collision, each at its own separation.
        angle = torch.linspace(0, 2 * math.pi, 11)[:10]
        ring = world.robot_radius[0] + world.radius[0] + 0.05 + 0.013 * torch.arange(10)
        ring = ring.to(world.dtype)
        world.position[0] = world.robot_position[0] + torch.stack(
            [ring * angle.cos(), ring * angle.sin()], -1
        ).to(world.dtype)
        world.velocity.zero_()
        result = world.step(torch.tensor([0]))  # action 0: stand still
        assert int(result.info["violation"].sum()) == 3  # every zone violated
        rewards.append(result.reward)
    assert float(rewards[0]) < 0
    assert torch.equal(rewards[0], rewards[1])


@pytest.mark.parametrize("kwargs", [{}, {"layout": "site", "human_policy": "linear"}])
def test_host_step_is_the_torch_step_in_casn_env(kwargs):
    host, reference = (
        CASNEnv(num_envs=1, n_humans=5, seed=9, **kwargs),
        CASNEnv(num_envs=1, n_humans=5, seed=9, **kwargs),
    )
    reference.world.host_step = False
    assert host.world.host_step
    torch.manual_seed(0)
    a = host.rollout(200, break_when_any_done=False)
    torch.manual_seed(0)
    b = reference.rollout(200, break_when_any_done=False)
    assert (a == b).all()
    assert int(a["next", "done"].sum()) >= 2


_finite32 = st.floats(-1e4, 1e4, width=32, allow_subnormal=True)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(_finite32, _finite32), min_size=1, max_size=24),
    st.sampled_from([np.float32, np.float64]),
)
def test_numpy_namespace_has_the_torch_bits(pairs, dtype):
    """Every operation of casn_marl.arrays on numpy arrays against the torch one."""
    x = np.array(pairs, dtype=dtype)  # [K, 2]
    t = torch.from_numpy(x.copy())
    same = lambda a, b: np.testing.assert_array_equal(a, b.numpy(), strict=True)
    same(NUMPY.norm(x), TORCH.norm(t))
    same(NUMPY.atan2(x[:, 1], x[:, 0]), TORCH.atan2(t[:, 1], t[:, 0]))
    for f in ("cos", "sin"):
        same(getattr(NUMPY, f)(x), getattr(TORCH, f)(t))
    same(NUMPY.remainder(x, 2 * math.pi), TORCH.remainder(t, 2 * math.pi))
    steps = np.arange(x.shape[0]).astype(dtype)
    same(NUMPY.pow(0.9**0.25, steps), TORCH.pow(0.9**0.25, torch.from_numpy(steps)))
    for k in (steps[-1:], steps[-1:].copy()):  # one env's step count: memoised, the same bits
        same(NUMPY.pow(0.9**0.25, k), TORCH.pow(0.9**0.25, torch.from_numpy(k.copy())))
    same(NUMPY.clip(x, 0.0, 1.0), TORCH.clip(t, 0.0, 1.0))
    same(NUMPY.clip(x, None, 2.5), TORCH.clip(t, None, 2.5))
    same(NUMPY.clamp_min(x, 1e-12), TORCH.clamp_min(t, 1e-12))
    for dim in (-1, -2):
        same(NUMPY.stack([x, -x], dim), TORCH.stack([t, -t], dim))
    same(NUMPY.amin(x, -1), TORCH.amin(t, -1))
    for dim in (0, 1):
        same(NUMPY.amin_inf(x, dim), TORCH.amin_inf(t, dim))
        empty = x[:0] if dim == 0 else x[:, :0]  # no workers: inf
        same(NUMPY.amin_inf(empty, dim), TORCH.amin_inf(torch.from_numpy(empty.copy()), dim))
    # Reductions over K terms, as over a crowd's N workers: contiguous, and along a stride.
    rows, columns = np.ascontiguousarray(x.T), x.T
    same(NUMPY.sum(rows, -1), TORCH.sum(torch.from_numpy(rows.copy()), -1))
    same(NUMPY.sum(columns, -1), TORCH.sum(t.T, -1))
    same(NUMPY.amin(rows, -1), TORCH.amin(torch.from_numpy(rows.copy()), -1))
    same(NUMPY.any(x > 0, 0), TORCH.any(t > 0, 0))
    same(NUMPY.all(x > 0, 0), TORCH.all(t > 0, 0))
    same(NUMPY.where(x > 0, x, float("inf")), TORCH.where(t > 0, t, float("inf")))
    same(NUMPY.one_hot(np.arange(3), 3), TORCH.one_hot(torch.arange(3), 3))
    # torch's remainder by a modulus per element (the vehicles' loops), not numpy's.
    m = np.abs(x[:, 1]) + 1
    same(NUMPY.remainder(x[:, 0], m), TORCH.remainder(t[:, 0], torch.from_numpy(m.copy())))
    # The stable sort (ties and infinities keep their order) and the gathers it feeds,
    # the index broadcast over the other dims.
    keys = np.where(x[:, 0] > 0, np.round(x[:, 0] / 100), np.inf)
    order = NUMPY.argsort(keys, -1)
    same(order, TORCH.argsort(torch.from_numpy(keys.copy()), -1))
    index = torch.from_numpy(order)
    same(NUMPY.take_along(x, order[:, None], 0), TORCH.take_along(t, index[:, None], 0))
    same(
        NUMPY.take_along(x[None, None], order[None, :3, None, None], -2),
        TORCH.take_along(t[None, None], index[None, :3, None, None], -2),
    )
    same(NUMPY.arange(5, x), TORCH.arange(5, t))
    same(NUMPY.zeros((2, 3), x), TORCH.zeros((2, 3), t))


@pytest.mark.parametrize("kwargs", [{"n_humans": 10}, {"n_humans": (5, 10), "max_humans": 10}])
def test_one_env_on_the_host_is_its_env_of_a_batch(kwargs):
    """The issue's promise: one env (host step, banked crowd) plays the same episode as
    that seed's env inside a batch of 64 (torch, live ORCA), whole episodes, every bit."""
    config = CrowdConfig(**kwargs)
    batch = CrowdWorld(config, 64)
    seeds = torch.arange(1000, 1064)
    g = torch.Generator().manual_seed(0)
    actions = torch.randint(0, 81, (200, 64), generator=g)
    for k in (0, 17, 63):
        one = HostCrowdWorld(config, 1)
        one.prefetch(seeds[k : k + 1])
        one.reset(seeds[k : k + 1])
        assert one.host_step and bool((one._bank_chunk >= 0).all())
        batch.reset(seeds)
        for t in range(200):
            a, b = one.step(actions[t, k : k + 1]), batch.step(actions[t])
            for x, y in [
                (one.position[0], batch.position[k]),
                (one.robot_position[0], batch.robot_position[k]),
                (a.reward[0], b.reward[k]),
                (a.separation[0], b.separation[k]),
                (a.done[0], b.done[k]),
            ]:
                assert torch.equal(x, y), (k, t)
            obs_one, obs_batch = one.robot_observation(), batch.robot_observation()
            for key in obs_one:
                assert torch.equal(obs_one[key][0], obs_batch[key][k]), (key, k, t)
            if bool(a.done[0]):
                break
        assert bool(a.done[0])  # whole episodes


@pytest.mark.parametrize("n, box, overlap", [(10, 3.6, False), (8, 2.5, True), (3, 30.0, False)])
def test_orca_lines_at_once_are_the_slot_by_slot_loop(monkeypatch, n, box, overlap):
    """Small batches compute every neighbour slot's ORCA line in one call, large ones slot
    by slot: the same lines, validity and velocities, bit for bit (overlapping and
    coincident agents, the collision branch, included; inactive slots and out-of-range
    neighbours too)."""
    g = torch.Generator().manual_seed(n)
    b = 300
    radii = 0.3 + 0.2 * torch.rand(b, n, generator=g)
    pos = torch.rand(b, n, 2, generator=g) * box
    if overlap:
        pos[:50, 1] = pos[:50, 0]  # coincident
    vel = torch.randn(b, n, 2, generator=g)
    if overlap:
        vel[:25, 1] = vel[:25, 0]  # coincident with identical velocities: undefined lines
    pref = torch.randn(b, n, 2, generator=g)
    speeds = 1.0 + 0.5 * torch.rand(b, n, generator=g)
    active = torch.rand(b, n, generator=g) > 0.15
    args = (pos, vel, pref, radii, speeds, active, n - 1, 100.0, 0.2, 4.0)
    monkeypatch.setattr(orca, "_ALL_SLOTS_AT_ONCE", 10**9)
    at_once = orca._dense_eager(*args)
    v_at_once, info = orca.orca_velocities(*args[:6], time_step=0.25, return_info=True)
    monkeypatch.setattr(orca, "_ALL_SLOTS_AT_ONCE", 0)
    by_slot = orca._dense_eager(*args)
    v_by_slot = orca.orca_velocities(*args[:6], time_step=0.25)
    for x, y in zip(at_once, by_slot, strict=True):
        assert x.shape == y.shape and torch.equal(x, y)
    assert torch.equal(v_at_once, v_by_slot)
    assert bool(info.needed_lp3.any()) or not overlap  # the infeasible case is exercised


def test_tensor_memo_keeps_a_value_only_while_its_inputs_are_unchanged():
    from casn_marl.world import TensorMemo

    calls = []
    x, y = torch.zeros(3), torch.ones(3)

    def build():
        calls.append(1)
        return x + y

    memo = TensorMemo(guard_result=True)
    first = memo.get([x, y], build)
    assert memo.get([x, y], build) is first and len(calls) == 1
    x[0] = 5.0  # an in-place edit bumps the version
    assert memo.get([x, y], build)[0] == 6.0 and len(calls) == 2
    assert memo.get([x, torch.ones(3)], build) is not None and len(calls) == 3  # replaced
    kept = memo.get([x, y], build)
    kept += 1  # a caller writing into the result drops it
    assert memo.get([x, y], build)[0] == 6.0


def test_policy_memo_is_the_policy_after_any_edit():
    """The world's memoised policy answer equals a fresh call of the policy, before and
    after an in-place edit of the state and after a step."""
    world = CrowdWorld(CrowdConfig(n_humans=5), 3)
    world.reset(torch.arange(3) + 1000)

    def fresh():
        return world.human_policy(world.crowd_state()).to(world.dtype)

    assert torch.equal(world.policy_actions(), fresh())
    world.position[1, 0] += 0.3
    assert torch.equal(world.policy_actions(), fresh())
    world.step(torch.zeros(3, dtype=torch.int64))
    assert torch.equal(world.policy_actions(), fresh())
