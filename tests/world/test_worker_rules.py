"""The multi-agent rules of the world: the dense worker reward and per-worker termination
(``worker_reward="progress"``, ``episode_end="workers"``), on torch and on the host."""

import pytest
import torch

from casn_marl.config import CrowdConfig
from casn_marl.world import CrowdWorld, HostCrowdWorld

MARL = dict(worker_reward="progress", episode_end="workers")
ROBOT = {"position": [0.0, -4.0], "goal": [0.0, 4.0]}


def _random_worker_steps(world, steps, seed=0):
    """``(non-zero, counted)``: worker-steps with a non-zero reward among the active
    workers of live envs not yet at their goal, under uniform random commands."""
    g = torch.Generator().manual_seed(seed)
    b, n = world.batch_size, world.config.max_humans
    world.reset(torch.arange(b))
    nonzero = counted = 0
    for t in range(steps):
        counting = world.active & ~world.reached & ~world.done[:, None]
        v = torch.rand(b, n, 2, generator=g) * 2 - 1
        robot = torch.randint(0, 81, (b,), generator=g)
        r = world.step(robot, v)
        nonzero += int(((r.worker_reward != 0) & counting).sum())
        counted += int(counting.sum())
        if bool(world.done.any()):
            ids = world.done.nonzero().squeeze(1)
            world.reset(1000 + t * b + ids, ids)
    return nonzero, counted


def test_progress_reward_is_dense_under_random_actions():
    nonzero, counted = _random_worker_steps(CrowdWorld(batch_size=16, n_humans=5, **MARL), 100)
    assert counted > 1000 and nonzero / counted >= 0.5
    # The goal-only reward is sparse: random workers almost never reach their goals.
    nonzero, counted = _random_worker_steps(CrowdWorld(batch_size=16, n_humans=5), 100)
    assert nonzero / counted < 0.05


def test_progress_reward_terms():
    cfg = dict(MARL, worker_goal_bonus=2.0, worker_collision_penalty=-0.5, worker_course_weight=0.0)
    w = CrowdWorld(batch_size=1, n_humans=3, human_policy=None, **cfg)
    crowd = {
        "robot": ROBOT,
        "workers": [
            {"position": [-3.0, 0.0], "goal": [3.0, 0.0]},  # walks toward its goal
            {"position": [2.0, 2.0], "goal": [2.0, 2.1]},  # arrives in one step
            {"position": [2.0, -2.0], "goal": [-2.0, -2.0]},  # stands still
        ],
    }
    w.reset_with_crowds([crowd], [0])
    v = torch.tensor([[[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]]])
    r = w.step(torch.zeros(1, dtype=torch.int64), v)
    assert r.worker_reward[0, 0] == pytest.approx(0.25)  # 1 m/s toward the goal for 0.25 s
    assert r.worker_reward[0, 1] == pytest.approx(2.0)  # within its radius: the bonus
    assert r.worker_reward[0, 2] == pytest.approx(0.0)
    assert r.worker_info["arrived"][0].tolist() == [False, True, False]
    assert bool(r.worker_terminated[0, 1]) and not bool(r.terminated[0])
    r = w.step(torch.zeros(1, dtype=torch.int64), v)
    assert r.worker_reward[0, 1] == 0.0  # done: nothing more
    assert torch.equal(w.velocity[0, 1], torch.zeros(2))  # a done worker stands

    two = {
        "robot": ROBOT,
        "workers": [
            {"position": [0.0, 0.0], "goal": [3.0, 0.0]},
            {"position": [0.5, 0.0], "goal": [-3.0, 0.0]},
        ],
    }
    w = CrowdWorld(batch_size=1, n_humans=2, human_policy=None, **cfg)
    w.reset_with_crowds([two], [0])
    r = w.step(torch.zeros(1, dtype=torch.int64), torch.zeros(1, 2, 2))
    assert r.worker_info["collision_worker"][0].tolist() == [True, True]
    assert r.worker_reward[0].tolist() == pytest.approx([-0.5, -0.5])


def test_robot_collision_is_penalised_and_does_not_end_the_episode():
    w = CrowdWorld(batch_size=1, n_humans=1, human_policy=None, **MARL)
    crowd = {"robot": ROBOT, "workers": [{"position": [0.0, -3.7], "goal": [3.0, -3.7]}]}
    w.reset_with_crowds([crowd], [0])
    r = w.step(torch.zeros(1, dtype=torch.int64), torch.zeros(1, 1, 2))
    assert bool(r.info["collision"][0]) and bool(r.worker_info["collision_robot"][0, 0])
    assert r.worker_reward[0, 0] == pytest.approx(-1.0)
    assert not bool(r.done[0]) and not bool(w.done[0])
    # CrowdNav's rule: the same collision ends the episode.
    w = CrowdWorld(batch_size=1, n_humans=1, human_policy=None)
    w.reset_with_crowds([crowd], [0])
    assert bool(w.step(torch.zeros(1, dtype=torch.int64), torch.zeros(1, 1, 2)).terminated[0])


def test_episode_ends_when_every_worker_is_at_its_goal():
    w = CrowdWorld(batch_size=4, n_humans=[2, 4], max_humans=4, human_policy="linear", **MARL)
    w.reset(torch.arange(4))
    for _ in range(w.config.max_steps):
        r = w.step(torch.zeros(4, dtype=torch.int64))  # the robot stands
        ended = r.done & r.live
        assert torch.equal(
            r.terminated[ended], (w.reached | ~w.active)[ended].all(-1)
        )  # terminated only when all arrived
        if bool(w.done.all()):
            break
    assert bool(w.done.all()) and bool(r.worker_terminated.any())
    assert torch.equal(w.reached, w.active)  # linear workers all arrive in 24 s


def test_host_stepper_has_the_torch_bits_in_the_multi_agent_mode():
    g = torch.Generator().manual_seed(1)
    kwargs = dict(
        batch_size=1,
        n_humans=5,
        worker_comfort_weight=0.1,
        worker_personal_space=0.5,
        worker_course_weight=0.5,
        **MARL,
    )
    host, ref = HostCrowdWorld(**kwargs), CrowdWorld(**kwargs)
    assert host.host_step
    for w in (host, ref):
        w.reset(torch.tensor([7]))
    for _ in range(60):
        v = torch.rand(1, 5, 2, generator=g) * 2 - 1
        a = torch.randint(0, 81, (1,), generator=g)
        x, y = host.step(a, v), ref.step(a, v)
        for k in ("reward", "worker_reward", "terminated", "truncated", "worker_terminated"):
            assert torch.equal(getattr(x, k), getattr(y, k)), k
        for k in x.worker_info:
            assert torch.equal(x.worker_info[k], y.worker_info[k]), k
        assert torch.equal(host.position, ref.position)
        if bool(ref.done[0]):
            break


def test_worker_fields_are_validated():
    with pytest.raises(ValueError, match="worker_reward"):
        CrowdConfig(worker_reward="dense")
    with pytest.raises(ValueError, match="episode_end"):
        CrowdConfig(episode_end="never")
    with pytest.raises(ValueError, match="worker_comfort_weight"):
        CrowdConfig(worker_comfort_weight=-1.0)
    with pytest.raises(ValueError, match="worker_course_weight"):
        CrowdConfig(worker_course_weight=-0.5)
    with pytest.raises(ValueError, match="worker_course_horizon"):
        CrowdConfig(worker_course_horizon=0.0)


def test_personal_space_penalty_grows_as_workers_come_closer():
    def reward(gap):
        w = CrowdWorld(
            batch_size=1, n_humans=2, human_policy=None, worker_personal_space=0.5, **MARL
        )
        two = {
            "robot": ROBOT,
            "workers": [
                {"position": [0.0, 0.0], "goal": [0.0, 3.0]},
                {"position": [0.6 + gap, 0.0], "goal": [0.6 + gap, 3.0]},
            ],
        }
        w.reset_with_crowds([two], [0])
        return w.step(torch.zeros(1, dtype=torch.int64), torch.zeros(1, 2, 2)).worker_reward[0]

    assert reward(1.0).tolist() == [0.0, 0.0]  # outside: no penalty
    assert reward(0.3).tolist() == pytest.approx([-0.2, -0.2])
    assert reward(0.1).tolist() == pytest.approx([-0.4, -0.4])


def _course_rewards(workers, velocity, **cfg):
    """The course term alone (every other term 0) after one step of two workers."""
    only = dict(
        worker_progress_weight=0.0,
        worker_goal_bonus=0.0,
        worker_collision_penalty=0.0,
        worker_robot_collision_penalty=0.0,
        worker_course_weight=1.0,
    )
    w = CrowdWorld(batch_size=1, n_humans=2, human_policy=None, **{**MARL, **only, **cfg})
    w.reset_with_crowds([{"robot": ROBOT, "workers": workers}], [0])
    v = torch.tensor([velocity], dtype=torch.float32)
    return w.step(torch.zeros(1, dtype=torch.int64), v).worker_reward[0].tolist()


def _pair(a, b):
    return [{"position": a, "goal": [5.0, 5.0]}, {"position": b, "goal": [-5.0, 5.0]}]


def test_course_penalty_splits_a_predicted_overlap_by_who_closes_in():
    # Head on, 1.5 m apart after the step, 0.2 m off axis: within 1 s they pass 0.2 m
    # apart, an overlap depth of 1 - 0.2 / 0.6; each closes at half the speed.
    head_on = _course_rewards(_pair([-1.0, 0.0], [1.0, 0.2]), [[1.0, 0.0], [-1.0, 0.0]])
    assert head_on == pytest.approx([-1 / 3, -1 / 3])
    # Walking into a standing worker: the walker pays the whole depth, the other nothing.
    into = _course_rewards(_pair([-1.0, 0.0], [0.0, 0.2]), [[1.0, 0.0], [0.0, 0.0]])
    assert into == pytest.approx([-2 / 3, 0.0])
    # The same course seen only 0.25 s ahead: still 1 m apart then, no penalty.
    assert _course_rewards(
        _pair([-1.0, 0.0], [1.0, 0.2]), [[1.0, 0.0], [-1.0, 0.0]], worker_course_horizon=0.25
    ) == pytest.approx([0.0, 0.0])
    # Passing wide, walking apart, or side by side: no course to pay for.
    wide = _course_rewards(_pair([-1.0, 0.0], [1.0, 0.7]), [[1.0, 0.0], [-1.0, 0.0]])
    apart = _course_rewards(_pair([-1.0, 0.0], [1.0, 0.0]), [[-1.0, 0.0], [1.0, 0.0]])
    abreast = _course_rewards(_pair([0.0, 0.0], [0.0, 0.8]), [[1.0, 0.0], [1.0, 0.0]])
    assert wide == apart == abreast == [0.0, 0.0]
    # Overlapping without closing in (0.3 m apart: depth 1 - 0.3 / 0.6): half each, the
    # less the faster they part.
    standing = _course_rewards(_pair([0.0, 0.0], [0.3, 0.0]), [[0.0, 0.0], [0.0, 0.0]])
    assert standing == pytest.approx([-0.25, -0.25])
    parting = _course_rewards(_pair([0.1, 0.0], [0.2, 0.0]), [[-0.4, 0.0], [0.4, 0.0]])
    assert parting == pytest.approx([-0.25, -0.25])  # 0.3 m apart after the step
    faster = _course_rewards(_pair([0.1, 0.0], [0.2, 0.0]), [[-0.8, 0.0], [0.8, 0.0]])
    assert faster == pytest.approx([-1 / 12, -1 / 12])  # 0.5 m apart
    # The weight scales it; 0 turns it off.
    half = _course_rewards(
        _pair([-1.0, 0.0], [1.0, 0.2]), [[1.0, 0.0], [-1.0, 0.0]], worker_course_weight=0.5
    )
    assert half == pytest.approx([-1 / 6, -1 / 6])
    off = _course_rewards(
        _pair([-1.0, 0.0], [1.0, 0.2]), [[1.0, 0.0], [-1.0, 0.0]], worker_course_weight=0.0
    )
    assert off == [0.0, 0.0]
    assert CrowdConfig().worker_course_weight == 1.0  # the default: docs/mappo.md's run


@pytest.mark.parametrize("world_class", [CrowdWorld, HostCrowdWorld])
@pytest.mark.parametrize("episode_end", ["workers", "robot"])
def test_ended_settles_each_worker_episode_once(world_class, episode_end):
    """``worker_info["ended"]`` is set once per active worker and episode: on its first
    arrival, or at the env's end for a worker that has not arrived; so the sum of
    ``arrived`` over that of ``ended`` is the goal rate of the ended worker-episodes."""
    b = 1 if world_class is HostCrowdWorld else 8
    cfg = dict(worker_reward="progress", episode_end=episode_end)
    world = world_class(batch_size=b, n_humans=4, max_humans=5, human_policy="orca", **cfg)
    world.reset(torch.arange(b))
    ended = torch.zeros(b, 5, dtype=torch.int64)
    arrived_total = ended_total = reached_total = slots_total = 0
    g = torch.Generator().manual_seed(1)
    for _ in range(world.config.max_steps + 1):
        active = world.active.clone()
        r = world.step(torch.randint(0, 81, (b,), generator=g))
        info = r.worker_info
        assert not bool((info["ended"] & ~active).any())  # padded slots never end
        assert not bool((info["arrived"] & ~info["ended"]).any())
        ended += info["ended"].long()
        arrived_total += int(info["arrived"].sum())
        ended_total += int(info["ended"].sum())
        if bool(world.done.all()):
            break
    assert bool(world.done.all())
    assert torch.equal(ended, world.active.long())  # once per active worker, none twice
    reached_total, slots_total = int((world.reached & world.active).sum()), int(world.active.sum())
    assert 0 < arrived_total == reached_total and ended_total == slots_total


def _walk_into_the_first_vehicle(penalty: float, layout: str = "site"):
    """One step of two workers on ``layout``: worker 0 set 0.1 m outside vehicle 0 (on a
    site) and walking into it, worker 1 standing far from everything; the robot stands."""
    cfg = dict(MARL, worker_equipment_collision_penalty=penalty, worker_course_weight=0.0)
    w = CrowdWorld(batch_size=1, n_humans=2, human_policy=None, layout=layout, **cfg)
    w.reset(torch.tensor([7]))
    v = torch.zeros(1, 2, 2)
    if layout != "open":
        centre, radius = w.equipment_position[0, 0], float(w.equipment_radius[0, 0])
        away = w.equipment_velocity[0, 0] / w.equipment_velocity[0, 0].norm()  # ahead of it
        w.position[0, 0] = centre + away * (radius + float(w.radius[0, 0]) + 0.1)
        v[0, 0] = -away  # 1 m/s into the vehicle: 0.25 m in the step
        w.position[0, 1] = w.robot_position[0] + torch.tensor([0.0, 1.0])
    return w.step(torch.zeros(1, dtype=torch.int64), v)


def test_a_worker_walking_into_a_vehicle_pays_the_equipment_penalty():
    hard, soft = _walk_into_the_first_vehicle(-1.0), _walk_into_the_first_vehicle(-0.25)
    assert hard.worker_info["collision_equipment"][0].tolist() == [True, False]
    assert not hard.worker_info["collision_robot"].any()
    gap = hard.worker_reward[0] - soft.worker_reward[0]
    assert gap.tolist() == pytest.approx([-0.75, 0.0])
    # The open world has no vehicle: no event, and the penalty changes no reward.
    a, b = _walk_into_the_first_vehicle(-1.0, "open"), _walk_into_the_first_vehicle(0.0, "open")
    assert not a.worker_info["collision_equipment"].any()
    assert torch.equal(a.worker_reward, b.worker_reward)
