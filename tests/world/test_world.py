"""The batched core: config validation, scenarios, determinism, separation, reward, metrics."""

import math
from dataclasses import replace

import pytest
import torch

from casn_marl import CrowdConfig, CrowdWorld, WorkerType, sample_crowd, summarize
from casn_marl.geometry import separation_along_step
from casn_marl.metrics import SUMMARY_KEYS, Event
from casn_marl.world import Outcome, robot_reward


# -- configuration --------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"human_radius": -0.3}, "human_radius"),
        ({"robot_radius": 0.0}, "robot_radius"),
        ({"n_humans": 12, "max_humans": 10}, "n_humans"),
        ({"type_mix": (0.5, 0.4, 0.2)}, "type_mix"),
        ({"type_mix": (0.5, 0.5)}, "type_mix"),
        ({"scenario": "spiral"}, "scenario"),
        ({"time_step": 0.0}, "time_step"),
        ({"time_step": -0.25}, "time_step"),
        ({"zones": (0.2, -0.3, 0.4)}, "zones"),
        ({"reward": "dense"}, "reward"),
        ({"n_humans": [5, -1]}, "n_humans"),
        ({"gamma": 1.5}, "gamma"),
        ({"time_step": float("nan")}, "time_step"),
    ],
)
def test_invalid_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CrowdConfig(**kwargs)


def test_unknown_config_field_is_named():
    with pytest.raises(ValueError, match="bogus"):
        CrowdConfig.from_kwargs(bogus=1)
    with pytest.raises(ValueError, match="bogus"):
        CrowdWorld(batch_size=2, bogus=3)


def test_config_defaults_follow_crowdnav():
    cfg = CrowdConfig()
    assert (cfg.time_step, cfg.time_limit, cfg.robot_radius, cfg.human_radius) == (
        0.25,
        25,
        0.3,
        0.3,
    )
    assert cfg.zones == (0.2, 0.3, 0.4)
    assert cfg.max_humans == 5
    assert CrowdConfig(n_humans=[5, 10]).max_humans == 10
    # CrowdNav times out once time >= 24 s: 97 steps of 0.25 s.
    assert cfg.max_steps == 97


def test_worker_type_zones():
    assert [t.default_zone for t in WorkerType] == [0.2, 0.3, 0.4]


# -- scenarios ------------------------------------------------------------------------------
def _min_pair_gap(points_a, points_b, radii_a, radii_b, same):
    d = torch.cdist(points_a, points_b) - radii_a[:, None] - radii_b[None, :]
    if same:
        d = d + torch.eye(len(points_a)) * 1e9
    return d.min()


@pytest.mark.parametrize("n", [5, 10])
def test_circle_crossing_rules(n):
    cfg = CrowdConfig(n_humans=n)
    crowd = sample_crowd(cfg, torch.arange(1000, 1100))
    p, g = crowd.position.double(), crowd.goal.double()
    assert torch.equal(crowd.active.sum(1), torch.full((100,), n))
    # Start on the radius-4 circle up to +-0.5 v_pref noise per coordinate, goal mirrored.
    assert torch.allclose(g, -p)
    dist = torch.linalg.vector_norm(p, dim=-1)
    assert (dist - 4).abs().max() <= 0.5 * math.sqrt(2) + 1e-6
    robot = torch.tensor([[0.0, -4.0], [0.0, 4.0]], dtype=torch.float64)
    for e in range(100):
        r = crowd.radius[e].double()
        # Every start keeps r_i + r_j + 0.2 from every other start and goal, and the robot's.
        assert _min_pair_gap(p[e], p[e], r, r, True) >= 0.2 - 1e-5
        assert _min_pair_gap(p[e], g[e], r, r, True) >= 0.2 - 1e-5
        assert (
            _min_pair_gap(p[e], robot, r, torch.full((2,), 0.3, dtype=torch.float64), False)
            >= 0.2 - 1e-5
        )


def test_square_crossing_rules():
    cfg = CrowdConfig(n_humans=10, scenario="square_crossing")
    crowd = sample_crowd(cfg, torch.arange(50))
    p, g = crowd.position, crowd.goal
    assert (p.abs() <= 5 + 1e-6).all() and (g.abs() <= 5 + 1e-6).all()
    # Start and goal on opposite sides of x = 0.
    assert (p[..., 0] * g[..., 0] <= 0).all()
    for e in range(50):
        r = crowd.radius[e]
        assert _min_pair_gap(p[e], p[e], r, r, True) >= 0.2 - 1e-5
        assert _min_pair_gap(g[e], g[e], r, r, True) >= 0.2 - 1e-5


def test_seed_fixes_the_crowd_whatever_the_batch():
    cfg = CrowdConfig(n_humans=[5, 6, 7, 8, 9, 10])
    alone = sample_crowd(cfg, torch.tensor([1234]))
    batch = sample_crowd(cfg, torch.tensor([7, 1234, 99, 1000]))
    for name in ("position", "goal", "worker_type", "active", "radius"):
        assert torch.equal(getattr(alone, name)[0], getattr(batch, name)[1]), name
    other = sample_crowd(cfg, torch.tensor([1235]))
    assert not torch.equal(alone.position, other.position)


def test_counts_types_and_attributes_are_drawn_per_seed():
    cfg = CrowdConfig(n_humans=[5, 10], type_mix=(0.2, 0.3, 0.5))
    crowd = sample_crowd(cfg, torch.arange(2000, 4000))
    counts = crowd.active.sum(1)
    assert set(counts.tolist()) == {5, 10}
    assert 0.45 < (counts == 5).double().mean() < 0.55
    types = crowd.worker_type[crowd.active]
    freq = torch.bincount(types, minlength=3).double() / types.numel()
    assert torch.allclose(freq, torch.tensor([0.2, 0.3, 0.5], dtype=torch.float64), atol=0.02)
    crowd = sample_crowd(CrowdConfig(n_humans=5, randomize_attributes=True), torch.arange(500))
    r, v = crowd.radius[crowd.active], crowd.v_pref[crowd.active]
    assert r.min() >= 0.3 and r.max() <= 0.5 and v.min() >= 0.5 and v.max() <= 1.5
    only_normal = sample_crowd(CrowdConfig(n_humans=10, type_mix=(1, 0, 0)), torch.arange(20))
    assert (only_normal.worker_type == 0).all()


def test_infeasible_crowd_is_a_clear_error():
    cfg = CrowdConfig(n_humans=40, circle_radius=1.0)
    with pytest.raises(ValueError, match="n_humans"):
        sample_crowd(cfg, torch.arange(2))


# -- world ----------------------------------------------------------------------------------
def _rollout(world, actions):
    traj = []
    for a in actions:
        r = world.step(a)
        traj.append(
            (
                world.robot_position.clone(),
                world.position.clone(),
                r.reward.clone(),
                r.info["event"].clone(),
            )
        )
    return traj


def test_world_trajectories_are_deterministic_per_seed():
    torch.manual_seed(0)
    actions = [torch.randint(0, 81, (3,)) for _ in range(40)]
    runs = []
    for _ in range(2):
        w = CrowdWorld(batch_size=3, n_humans=[5, 10], human_policy="social_force")
        w.reset(torch.tensor([2000, 2001, 2002]))
        runs.append(_rollout(w, actions))
    for a, b in zip(*runs):
        for x, y in zip(a, b):
            assert torch.equal(x, y)


def test_partial_reset_leaves_other_envs_alone():
    w = CrowdWorld(batch_size=3, n_humans=5, human_policy="linear")
    w.reset(torch.tensor([1, 2, 3]))
    for _ in range(3):
        w.step(torch.full((3,), 25))
    before = w.position.clone(), w.robot_position.clone(), w.time.clone()
    w.reset(torch.tensor([42]), env_ids=torch.tensor([1]))
    assert torch.equal(w.position[[0, 2]], before[0][[0, 2]])
    assert torch.equal(w.robot_position[[0, 2]], before[1][[0, 2]])
    assert w.time[1] == 0 and w.time[0] == before[2][0]
    fresh = CrowdWorld(batch_size=1, n_humans=5, human_policy="linear")
    fresh.reset(torch.tensor([42]))
    assert torch.equal(fresh.position[0], w.position[1])


def test_step_before_reset_and_bad_reset_input():
    w = CrowdWorld(batch_size=2, human_policy="linear")
    with pytest.raises(RuntimeError, match="reset"):
        w.step(torch.zeros(2, dtype=torch.int64))
    with pytest.raises(ValueError, match="seeds"):
        w.reset(torch.tensor([1, 2, 3]))
    with pytest.raises(ValueError, match="n_humans"):
        w.reset(torch.tensor([1, 2]), n_humans=torch.tensor([5, 11]))
    with pytest.raises(ValueError, match="batch_size"):
        CrowdWorld(batch_size=0)


def test_finished_envs_stay_frozen_until_reset():
    w = CrowdWorld(batch_size=2, n_humans=5, human_policy="static")
    w.reset(torch.tensor([5, 6]))
    # Put a worker on env 0's robot: it collides at the first step.
    w.position[0, 0] = w.robot_position[0]
    r = w.step(torch.zeros(2, dtype=torch.int64))
    assert r.terminated.tolist() == [True, False]
    assert r.info["event"][0] == Event.COLLISION and r.reward[0] == pytest.approx(-0.25)
    frozen = w.robot_position[0].clone()
    r = w.step(torch.full((2,), 25))
    assert torch.equal(w.robot_position[0], frozen) and not r.live[0]
    assert r.reward[0] == 0 and not r.terminated[0]


def test_static_in_activity_workers_stay_at_their_work_spot():
    w = CrowdWorld(batch_size=8, n_humans=10, static_in_activity=True, human_policy="linear")
    w.reset(torch.arange(8))
    assert w.static.any()
    assert torch.equal(w.static, (w.worker_type == WorkerType.IN_ACTIVITY) & w.active)
    spot = w.position.clone()
    for _ in range(10):
        w.step(torch.zeros(8, dtype=torch.int64))
    assert torch.equal(w.position[w.static], spot[w.static])
    moving = w.active & ~w.static
    assert (w.position[moving] != spot[moving]).any()


def test_workers_keep_running_their_policy_at_the_goal():
    w = CrowdWorld(batch_size=1, n_humans=1, human_policy="linear", worker_goal_reward=1.0)
    w.reset(torch.tensor([3]))
    w.position[0, 0] = w.goal[0, 0] + torch.tensor([0.1, 0.0])
    r = w.step(torch.zeros(1, dtype=torch.int64))
    # CrowdNav's preferred velocity is goal - position capped at v_pref: it homes in slowly.
    assert torch.allclose(w.position[0, 0] - w.goal[0, 0], torch.tensor([0.075, 0.0]), atol=1e-6)
    assert r.worker_reward[0, 0] == 1.0
    r = w.step(torch.zeros(1, dtype=torch.int64))
    assert r.worker_reward[0, 0] == 0.0  # paid once


# -- separation and reward ------------------------------------------------------------------
def test_separation_is_the_closest_approach_along_the_step():
    g = torch.Generator().manual_seed(0)
    b, n, dt = 64, 6, 0.25
    rp, rv = torch.randn(b, 2, generator=g), torch.randn(b, 2, generator=g)
    hp, hv = torch.randn(b, n, 2, generator=g) * 2, torch.randn(b, n, 2, generator=g)
    rr, hr = torch.full((b,), 0.3), torch.full((b, n), 0.3)
    sep = separation_along_step(rp, rv, rr, hp, hv, hr, dt).double()
    s = torch.linspace(0, 1, 20001, dtype=torch.float64)[:, None, None, None]
    rel = (hp - rp[:, None]).double() + s * ((hv - rv[:, None]).double() * dt)
    brute = torch.linalg.vector_norm(rel, dim=-1).amin(0) - 0.6
    assert torch.allclose(sep, brute, atol=1e-6)


def _reward_case(separation, types, **cfg):
    config = CrowdConfig(**cfg)
    w = CrowdWorld(config, batch_size=1, human_policy="static")
    n = len(separation)
    state = replace(
        w.state(), worker_type=torch.tensor([types]), active=torch.ones(1, n, dtype=torch.bool)
    )
    f = torch.zeros(1, dtype=torch.bool)
    outcome = Outcome(timeout=f, collision=f, success=f)
    return robot_reward(
        state, torch.tensor([separation]), outcome, config, w.reward_zones, w.discomfort_factor
    )


def test_casn_reward_is_eq4_over_the_most_violated_worker():
    # normal at 0.15 (zone 0.2), in-activity at 0.25 (zone 0.4): the latter is worse.
    r = _reward_case([0.15, 0.25, 1.0], [0, 2, 1], n_humans=3, discomfort_factor=0.5)
    assert r.item() == pytest.approx(0.5 * (0.25 - 0.4) * 0.25)
    r = _reward_case(
        [0.15, 0.25, 1.0], [0, 2, 1], n_humans=3, aggregation="sum", discomfort_factor=0.5
    )
    assert r.item() == pytest.approx(0.5 * 0.25 * ((0.15 - 0.2) + (0.25 - 0.4)))
    r = _reward_case([0.15, 0.25], [0, 2], n_humans=2, discomfort_factor=(1.0, 1.0, 2.0))
    assert r.item() == pytest.approx(2.0 * (0.25 - 0.4) * 0.25)
    assert _reward_case([0.45, 0.35], [2, 1], n_humans=2).item() == 0.0


def test_casn_rewards_default_factor_is_the_trainer_files_per_type_one():
    """reward="casn" without a factor: 0.5, 1.5, 2.5 by type (what every trainer file
    trains with); "uniform": CrowdNav's 0.5; the factor follows a replaced reward unless
    one was given."""
    from casn_marl.config import DISCOMFORT_FACTORS
    from casn_marl.training.base import EnvConfig

    casn = CrowdConfig()
    assert casn.discomfort_factor == DISCOMFORT_FACTORS["casn"] == (0.5, 1.5, 2.5)
    assert tuple(EnvConfig().casn_discomfort_factor) == DISCOMFORT_FACTORS["casn"]
    # in-activity at 0.25 (zone 0.4), normal at 0.15 (zone 0.2): f = 2.5 and 0.5.
    r = _reward_case([0.15, 0.25], [0, 2], n_humans=2)
    assert r.item() == pytest.approx(2.5 * (0.25 - 0.4) * 0.25)
    assert CrowdConfig(reward="uniform").discomfort_factor == (0.5, 0.5, 0.5)
    assert casn.replace(reward="uniform").discomfort_factor == (0.5, 0.5, 0.5)
    assert casn.replace(reward="uniform").replace(reward="casn") == casn
    given = CrowdConfig(discomfort_factor=(1.0, 1.5, 2.5))
    assert given.replace(reward="uniform").discomfort_factor == (1.0, 1.5, 2.5)
    assert CrowdConfig(discomfort_factor=0.5).replace(n_humans=3).discomfort_factor == (0.5,) * 3


def test_uniform_reward_is_crowdnavs_single_zone():
    r = _reward_case([0.25, 0.15], [2, 0], n_humans=2, reward="uniform")
    assert r.item() == pytest.approx(0.5 * (0.15 - 0.2) * 0.25)
    assert _reward_case([0.25], [2], n_humans=1, reward="uniform").item() == 0.0


def test_success_timeout_and_episode_sums():
    w = CrowdWorld(batch_size=2, n_humans=1, human_policy="static", gamma=0.9)
    w.reset(torch.tensor([1, 2]))
    w.position[:] = 100.0  # out of the way
    w.robot_position[0] = w.robot_goal[0] - torch.tensor([0.0, 0.5])
    up = 1 + 4 * 5 + 4  # heading pi/2 at full speed
    r = w.step(torch.tensor([up, 0]))
    assert r.info["success"].tolist() == [True, False]
    assert r.reward[0] == 1.0 and r.episode["steps"][0] == 1 and r.episode["nav_time"][0] == 0.25
    steps = 1
    while not w.done[1]:
        r = w.step(torch.tensor([0, 0]))
        steps += 1
    assert r.info["timeout"][1] and r.truncated[1] and not r.terminated[1]
    assert steps == w.config.max_steps and r.episode["nav_time"][1] == pytest.approx(24.25)
    assert r.reward[1] == 0


def test_violation_flags_and_discounted_return():
    w = CrowdWorld(
        batch_size=1, n_humans=2, human_policy="static", gamma=0.9, discomfort_factor=0.5
    )
    w.reset(torch.tensor([9]))
    w.worker_type[0] = torch.tensor([2, 0])
    rp = w.robot_position[0]
    w.position[0, 0] = rp + torch.tensor([0.6 + 0.3, 0.0])  # separation 0.3 < 0.4
    w.position[0, 1] = rp + torch.tensor([-(0.6 + 0.25), 0.0])  # 0.25 > 0.2
    rewards = []
    for _ in range(3):
        r = w.step(torch.zeros(1, dtype=torch.int64))
        rewards.append(r.reward.item())
        assert r.info["violation"][0].tolist() == [False, False, True]
        assert r.info["violation_separation"][0, 2] == pytest.approx(0.3, abs=1e-6)
        assert r.info["event"][0] == Event.VIOLATION
    assert rewards[0] == pytest.approx(0.5 * (0.3 - 0.4) * 0.25, abs=1e-7)
    disc = 0.9**0.25
    expected = sum(disc**t * x for t, x in enumerate(rewards))
    assert r.episode["discounted_return"][0] == pytest.approx(expected, abs=1e-7)
    assert r.episode["violation_steps"][0].tolist() == [0, 0, 3]


def test_summarize_follows_crowdnav_definitions():
    episodes = {
        "success": torch.tensor([True, True, False, False]),
        "collision": torch.tensor([False, False, True, False]),
        "timeout": torch.tensor([False, False, False, True]),
        "nav_time": torch.tensor([10.0, 12.0, 3.0, 24.25]),
        "steps": torch.tensor([40, 48, 12, 97]),
        "violation_steps": torch.tensor([[1, 0, 2], [0, 0, 0], [3, 0, 0], [0, 0, 0]]),
        "violation_separation_sum": torch.tensor(
            [[0.1, 0, 0.6], [0, 0, 0], [0.3, 0, 0], [0, 0, 0]]
        ),
    }
    s = summarize(episodes)
    assert tuple(s) == SUMMARY_KEYS
    assert s["episodes"] == 4 and s["success_rate"] == 0.5 and s["collision_rate"] == 0.25
    assert s["timeout_rate"] == 0.25
    assert s["avg_duration_s"] == pytest.approx(11.0)  # successful episodes only
    assert s["violation_freq_small"] == pytest.approx(4 / 197)
    assert s["violation_dist_small"] == pytest.approx(0.4 / 4)
    assert s["violation_freq_medium"] == 0 and s["violation_dist_medium"] is None
    assert s["violation_dist_large"] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="steps"):
        summarize({k: v for k, v in episodes.items() if k != "steps"})


def test_robot_observation_is_goal_frame():
    w = CrowdWorld(batch_size=1, n_humans=1, human_policy="static")
    w.reset(torch.tensor([0]))
    w.robot_goal[0] = torch.tensor([4.0, 0.0])  # goal along +x: the frame is the world's
    w.robot_position[0] = torch.tensor([0.0, 0.0])
    w.robot_velocity[0] = torch.tensor([0.0, 1.0])
    w.position[0, 0] = torch.tensor([1.0, 2.0])
    w.worker_type[0, 0] = 1
    obs = w.robot_observation()
    assert torch.allclose(obs["robot_state"][0], torch.tensor([4.0, 1.0, 0.0, 0.3, 0.0, 1.0]))
    row = obs["workers"][0, 0]
    assert torch.allclose(row[:2], torch.tensor([1.0, 2.0]))
    assert row[5] == pytest.approx(math.sqrt(5)) and row[6] == pytest.approx(0.6)
    assert row[7:].tolist() == pytest.approx([0, 1, 0, 0.3])
    # Rotating the goal to +y rotates the frame by 90 degrees.
    w.robot_goal[0] = torch.tensor([0.0, 4.0])
    row = w.robot_observation()["workers"][0, 0]
    assert torch.allclose(row[:2], torch.tensor([2.0, -1.0]), atol=1e-6)


def test_goal_frame_actions_turn_with_the_goal():
    """action_frame="goal": rotation 0 heads at the goal from anywhere; "world" does not."""
    from casn_marl.actions import action_table

    table = action_table()
    straight = 5  # rotation 0, full speed: (1, 0) in the table's own frame
    assert torch.allclose(table[straight], torch.tensor([1.0, 0.0]))
    starts = torch.tensor([[0.0, -4.0], [3.0, 1.0], [-2.0, 2.0]])
    for frame in ("world", "goal"):
        w = CrowdWorld(batch_size=3, n_humans=0, human_policy="static", action_frame=frame)
        w.reset(torch.arange(3))
        w.robot_position[:] = starts
        to_goal = w.robot_goal - starts
        unit = to_goal / to_goal.norm(dim=-1, keepdim=True)
        w.step(torch.full((3,), straight))
        moved = (w.robot_position - starts) / w.config.time_step
        expected = unit if frame == "goal" else table[straight].expand(3, 2)
        torch.testing.assert_close(moved, expected, atol=1e-5, rtol=0)
        # The lookahead's candidates decode the same way as step().
        v, _ = w.candidate_actions()
        assert v.shape == (3, 81, 2)
        torch.testing.assert_close(v[:, straight], w.robot_velocity, atol=1e-6, rtol=0)
        # Speeds are the table's whatever the frame.
        torch.testing.assert_close(v.norm(dim=-1), table.norm(dim=-1).expand(3, 81))
    with pytest.raises(ValueError, match="action_frame"):
        CrowdWorld(batch_size=1, action_frame="goal", kinematics="unicycle")
    with pytest.raises(ValueError, match="action_frame"):
        CrowdWorld(batch_size=1, action_frame="robot")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_world_matches_cpu():
    actions = [torch.randint(0, 81, (4,)) for _ in range(20)]
    out = []
    for device in ("cpu", "cuda"):
        w = CrowdWorld(batch_size=4, n_humans=[5, 10], device=device, human_policy="orca")
        w.reset(torch.arange(4))
        for a in actions:
            w.step(a.to(device))
        out.append(w.position.cpu())
    assert torch.allclose(out[0], out[1], atol=1e-4)


def test_worker_own_rows_read_back_through_their_one_layout():
    from casn_marl.world import WORKER_OWN_COLUMNS, WORKER_OWN_DIM, read_worker_own

    assert max(c.stop for c in WORKER_OWN_COLUMNS.values()) == WORKER_OWN_DIM
    w = CrowdWorld(CrowdConfig(n_humans=5, max_humans=7, randomize_attributes=True), 3)
    w.reset(torch.arange(3) + 40)
    w.step(torch.zeros(3, dtype=torch.int64))
    col = read_worker_own(w.worker_observation()["own"])
    for k in ("position", "velocity", "goal", "radius", "v_pref", "worker_type"):
        assert torch.equal(col[k], getattr(w, k)), k
    assert torch.equal(col["zone"], w.worker_zone())


def test_reset_separation_is_the_surface_distance_now():
    from casn_marl.metrics import STEP_INFO_KEYS, start_metrics

    w = CrowdWorld(CrowdConfig(n_humans=4, max_humans=6), 2)
    w.reset(torch.tensor([3, 4]))
    sep = w.separation_now()
    centre = torch.linalg.vector_norm(w.position - w.robot_position[:, None], dim=-1)
    brute = torch.where(w.active, centre - w.radius - w.robot_radius[:, None], float("inf"))
    torch.testing.assert_close(sep, brute)
    assert torch.equal(w.separation_now(torch.tensor([1])), sep[1:])
    info = start_metrics(sep)
    assert tuple(info) == STEP_INFO_KEYS
    assert torch.equal(info["min_separation"], brute.amin(dim=1))
    assert not info["violation"].any() and not info["collision"].any()
    assert (info["event"] == Event.NONE).all()
    assert start_metrics(sep[:, :0])["min_separation"].isinf().all()  # no workers


def test_reset_with_a_stage_config_starts_from_it_and_keeps_the_worlds():
    base = CrowdConfig(n_humans=5, max_humans=6)
    stage = base.replace(scenario="square_crossing", n_humans=6)
    w = CrowdWorld(base, 2)
    w.reset(torch.tensor([7, 8]), config=stage)
    ref = sample_crowd(stage, torch.tensor([7, 8]))
    assert torch.equal(w.position, ref.position) and torch.equal(w.goal, ref.goal)
    assert w.config is base  # the step still runs under the world's config
    w.reset(torch.tensor([7, 8]))
    assert torch.equal(w.position, sample_crowd(base, torch.tensor([7, 8])).position)
    with pytest.raises(ValueError, match="config: max_humans=9"):
        w.reset(torch.tensor([7, 8]), config=base.replace(max_humans=9))


@pytest.mark.parametrize(
    ("module", "moved"),
    [
        (
            "casn_marl.core",
            {
                "CrowdWorld": "casn_marl.world.CrowdWorld",
                "WorldState": "casn_marl.world.WorldState",
                "transition": "casn_marl.world.transition",
                "robot_observation": "casn_marl.world.rules.observe_robot",
            },
        ),
        (
            "casn_marl.bank",
            {
                "CrowdBank": "casn_marl.world.bank.CrowdBank",
                "banks_trajectories": "casn_marl.world.bank.banks_trajectories",
                "clip_worker_velocity": "casn_marl.world.rules.cap_worker_velocity",
            },
        ),
    ],
)
def test_old_world_modules_still_import_and_warn(module, moved):
    """casn_marl.core and casn_marl.bank moved to casn_marl.world: the old paths are aliases
    that warn on import and give the same objects (old function names included)."""
    import importlib
    import sys

    sys.modules.pop(module, None)
    with pytest.warns(DeprecationWarning, match="casn_marl.world"):
        old = importlib.import_module(module)
    for name, new in moved.items():
        where, _, attr = new.rpartition(".")
        assert getattr(old, name) is getattr(importlib.import_module(where), attr), name


def test_state_dict_keys_and_dtypes_are_the_checkpoint_format():
    """The keys and dtypes old checkpoints hold: the state's fields, then the episode sums."""
    world = CrowdWorld(CrowdConfig(n_humans=5), 2, dtype=torch.float64)
    world.reset(torch.arange(2))
    state = world.state_dict()
    floats = {"robot_position", "robot_velocity", "robot_goal", "robot_heading", "robot_radius",
              "robot_v_pref", "position", "velocity", "goal", "radius", "v_pref", "time",
              "episode.violation_separation_sum", "episode.discounted_return"}  # fmt: skip
    ints = {"worker_type", "seed", "episode.steps", "episode.violation_steps"}
    bools = {"active", "static", "reached", "done", "needs_reset"}
    assert set(state) == floats | ints | bools
    for key, value in state.items():
        want = torch.float64 if key in floats else torch.int64 if key in ints else torch.bool
        assert value.dtype == want, key
    other = CrowdWorld(CrowdConfig(n_humans=5), 2, dtype=torch.float64)
    broken = {k: v for k, v in state.items() if k != "episode.steps"}
    with pytest.raises(ValueError, match="episode.steps"):
        other.load_state_dict(broken)
    assert bool(other.needs_reset.all())  # nothing was written
    other.load_state_dict(state)
    for key, value in other.state_dict().items():
        assert torch.equal(value, state[key]), key


def test_the_progress_weight_adds_the_metres_gained_on_steps_that_end_nothing():
    """``robot_progress_weight`` w: a running step's reward gains ``w * (|g - p| - |g - p'|)``
    over the paper's; steps that end an episode keep theirs; w = 0 is the paper's reward."""
    worlds = [CrowdWorld(CrowdConfig(n_humans=5, robot_progress_weight=w), 64) for w in (0.0, 0.4)]
    for world in worlds:
        world.reset(torch.arange(64))
    g = torch.Generator().manual_seed(0)
    gained_any = ended_any = False
    for _ in range(105):  # past the 25 s timeout
        action = torch.randint(0, 81, (64,), generator=g)
        before = torch.linalg.vector_norm(worlds[0].robot_goal - worlds[0].robot_position, dim=-1)
        paper, shaped = (world.step(action) for world in worlds)
        after = torch.linalg.vector_norm(worlds[0].robot_goal - worlds[0].robot_position, dim=-1)
        assert torch.equal(worlds[0].robot_position, worlds[1].robot_position)
        live = paper.live
        running = live & ~paper.done
        expected = paper.reward + 0.4 * (before - after)
        torch.testing.assert_close(shaped.reward[running], expected[running])
        assert torch.equal(shaped.reward[live & paper.done], paper.reward[live & paper.done])
        gained_any |= bool(((before - after)[running] > 0).any())
        ended_any |= bool((live & paper.done).any())
    assert gained_any and ended_any
    with pytest.raises(ValueError, match="robot_progress_weight"):
        CrowdConfig(robot_progress_weight=-1.0)


def test_the_progress_gate_withholds_gains_inside_any_zone_and_keeps_every_loss():
    """``robot_progress_outside_zones``: a running step inside a worker's or a vehicle's zone
    gets no reward for the metres it gained, but is still charged for those it lost; a step
    outside every zone gets the whole term."""
    configs = [
        CrowdConfig(
            n_humans=10, layout="site", robot_progress_weight=w, robot_progress_outside_zones=gate
        )
        for w, gate in ((0.0, False), (0.4, True))
    ]
    worlds = [CrowdWorld(config, 64) for config in configs]
    for world in worlds:
        world.reset(torch.arange(64))
    g = torch.Generator().manual_seed(1)
    withheld = paid = charged = 0
    for t in range(60):
        action = torch.randint(0, 81, (64,), generator=g)
        before = torch.linalg.vector_norm(worlds[0].robot_goal - worlds[0].robot_position, dim=-1)
        paper, gated = (world.step(action) for world in worlds)
        after = torch.linalg.vector_norm(worlds[0].robot_goal - worlds[0].robot_position, dim=-1)
        assert torch.equal(worlds[0].robot_position, worlds[1].robot_position)
        running = paper.live & ~paper.done
        inside = paper.info["violation"].any(-1) | paper.info["violation_equipment"]
        gained = before - after
        paid_gain = torch.where(inside & (gained > 0), 0.0, gained)
        torch.testing.assert_close(gated.reward[running], (paper.reward + 0.4 * paid_gain)[running])
        withheld += int((running & inside & (gained > 0)).sum())
        charged += int((running & inside & (gained < 0)).sum())
        paid += int((running & ~inside & (gained > 0)).sum())
        for world, result in zip(worlds, (paper, gated)):
            if bool(result.done.any()):
                ended = result.done.nonzero().squeeze(1)
                world.reset(1000 * (t + 1) + ended, ended)
    assert withheld > 0 and charged > 0 and paid > 0, (withheld, charged, paid)
