"""The multi-agent mode through the views: per-agent termination, real agents by default,
the group name and the workers' infos (issue 36)."""

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

import casn_marl
from casn_marl.torchrl import CASNEnv

FAST = "linear"


def test_workers_as_agents_gets_exactly_the_agents_asked_for():
    env = CASNEnv(2, n_humans=5, workers_as_agents=True, human_policy=FAST)
    assert env.config.max_humans == 5 and env.n_agents == 6
    assert env.full_action_spec["worker", "action"].shape == (2, 5, 2)
    pz = casn_marl.parallel_env(n_humans=5, workers_as_agents=True)
    assert pz.possible_agents == ["robot_0"] + [f"worker_{i}" for i in range(5)]
    # Padded slots on request, masked; a curriculum sets the slots to its largest stage.
    padded = CASNEnv(2, n_humans=5, max_humans=10, workers_as_agents=True, human_policy=FAST)
    assert padded.reset()["worker", "mask"].sum(-1).tolist() == [5, 5]
    staged = CASNEnv(
        2, workers_as_agents=True, human_policy=FAST, curriculum="curricula/density_5_to_10.toml"
    )
    assert staged.config.max_humans == staged.curriculum.max_count
    # The robot alone keeps its 10 slots (the shipped policies' observation).
    assert CASNEnv(2, n_humans=5, human_policy=FAST).config.max_humans == 10


def test_torchrl_workers_are_done_one_by_one():
    env = CASNEnv(4, n_humans=[2, 4], workers_as_agents=True, robot_policy="static", seed=3)
    assert env.config.episode_end == "workers" and env.config.worker_reward == "progress"
    module = env.human_policy_module()
    td = env.reset()
    seen_partial = False
    for _ in range(env.max_steps):
        out = env.step(module(td))["next"]
        done = out["worker", "done"][..., 0]
        env_done = out["done"][:, 0]
        mask = out["worker", "mask"]
        assert torch.equal(out["worker", "terminated"][..., 0] & mask, env.world.reached & mask)
        assert bool(done[env_done].all())  # the env's end ends every worker
        seen_partial |= bool((done.any(-1) & ~done.all(-1) & ~env_done).any())
        if bool(env_done.all()):
            break
        td = out
    assert seen_partial and bool(env_done.all())
    assert not bool(out["truncated"].any())  # ORCA workers all arrived before the timeout


def test_worker_group_names_every_worker_key():
    env = CASNEnv(
        3, n_humans=3, workers_as_agents=True, worker_group="agents", robot_policy="orca",
        observation_mode="flat", info_dtype=torch.float32, human_policy=FAST,
    )  # fmt: skip
    check_env_specs(env, seed=None)
    assert env.group_map == {"agents": ["worker_0", "worker_1", "worker_2"]}
    assert env.action_key == ("agents", "action") and env.reward_key == ("agents", "reward")
    data = env.rollout(4)
    assert data["next", "agents", "info", "collision_worker"].dtype == torch.float32
    with pytest.raises(ValueError, match="worker_group"):
        CASNEnv(1, workers_as_agents=True, worker_group="robot")


def test_pettingzoo_workers_leave_agents_at_their_goal():
    from pettingzoo.test import parallel_api_test

    parallel_api_test(casn_marl.parallel_env(n_humans=3, workers_as_agents=True), num_cycles=100)
    env = casn_marl.parallel_env(n_humans=5, workers_as_agents=True, human_policy="linear")
    env.reset(seed=3)
    counts = []
    while env.agents:
        _, rewards, terms, truncs, _ = env.step({"robot_0": 0})
        gone = [a for a in terms if a not in env.agents]
        if env.agents:  # mid-episode: only arrived workers leave
            assert all(terms[a] and not truncs[a] for a in gone) and "robot_0" not in gone
        counts.append(len(env.agents))
    assert counts[0] == 6 and len(set(counts)) > 2  # the workers left one by one


def test_random_workers_get_a_dense_reward_in_the_pettingzoo_view():
    env = casn_marl.parallel_env(n_humans=5, workers_as_agents=True)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    nonzero = total = 0
    while env.agents:
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents[1:]}
        _, rewards, _, _, _ = env.step({"robot_0": 0, **actions})
        values = [r for a, r in rewards.items() if a != "robot_0"]
        nonzero += sum(r != 0 for r in values)
        total += len(values)
    assert total > 100 and nonzero / total >= 0.5


def test_relative_worker_observation_is_relative_and_nearest_first():
    from casn_marl.torchrl import RelativeWorkerObservation

    k = 3  # two workers and the robot
    own = torch.tensor([1.0, 2.0, 0.5, 0.0, 4.0, 2.0, 0.3, 1.0, 1.0, 0.0, 0.0, 0.2])
    rows = torch.tensor(
        [
            [0.0, 0.0, 0.0, 0.0, 0.0],  # its own slot: never seen
            [4.0, 2.0, -1.0, 0.0, 0.3],  # 3 m away
            [1.0, 3.0, 0.0, 0.0, 0.3],  # 1 m away
        ]
    )
    seen = torch.tensor([0.0, 1.0, 1.0])
    x = torch.cat([own, rows.flatten(), seen])[None, None]  # [1, 1, 12 + 3 * 6]
    out = RelativeWorkerObservation(k)(x)[0, 0]
    assert out.shape == x.shape[-1:]
    assert out[:2].tolist() == [3.0, 0.0]  # the goal from the worker
    assert torch.equal(out[2:12], own[2:])
    others = out[12:27].view(k, 5)
    assert others[0].tolist() == [0.0, 1.0, -0.5, 0.0, pytest.approx(0.3)]  # nearest
    assert others[1].tolist() == [3.0, 0.0, -1.5, 0.0, pytest.approx(0.3)]
    assert others[2].tolist() == [0.0] * 5  # the unseen row, last
    assert out[27:].tolist() == [1.0, 1.0, 0.0]
    with pytest.raises(ValueError, match="n_others=4"):
        RelativeWorkerObservation(4)(x)
