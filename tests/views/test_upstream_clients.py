"""Client code runs on the envs as it would on others': vector envs play
distinct crowds, ParallelEnv workers their own, flat observations for MLP-only clients."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

import casn_marl
from casn_marl.observations import ROBOT_PARTS, WORKER_PARTS
from casn_marl.pettingzoo_env import ROBOT, SEED_STREAM_STRIDE
from casn_marl.torchrl import CASNEnv

FAST = "linear"  # a cheap human policy where the test is not about the crowd's motion
SHORT = dict(time_limit=3.0)  # 8 steps an episode: many episodes in little time


def _crowd(env) -> np.ndarray:
    """The current episode's worker starts and goals ``[N, 4]`` (B = 1 views)."""
    w = env.unwrapped.world if hasattr(env, "unwrapped") else env.world
    return torch.cat([w.position[0], w.goal[0]], -1).numpy().copy()


# -- unseeded resets play distinct crowds --------------------------------------------------
def test_make_vec_sub_envs_play_distinct_crowds_in_every_episode():
    envs = gymnasium.make_vec(
        casn_marl.gym_env.ENV_ID, num_envs=4, vectorization_mode="sync", n_humans=3, **SHORT
    )
    envs.reset(seed=0)
    seen = {i: [e.unwrapped.episode_seed] for i, e in enumerate(envs.envs)}
    crowds = [_crowd(e) for e in envs.envs]
    for _ in range(30):  # 8-step episodes: about 3 more episodes per sub-env
        envs.step(np.zeros(4, dtype=np.int64))
        for i, e in enumerate(envs.envs):
            if e.unwrapped.episode_seed != seen[i][-1]:
                seen[i].append(e.unwrapped.episode_seed)
                crowds.append(_crowd(e))
    seeds = [s for per_env in seen.values() for s in per_env]
    assert min(len(v) for v in seen.values()) >= 3
    assert len(set(seeds)) == len(seeds)  # before: sub-env 1 replayed sub-env 0's seeds
    assert len({c.tobytes() for c in crowds}) == len(crowds)
    assert [v[0] for v in seen.values()] == [0, 1, 2, 3]  # make_vec's seed + i
    envs.close()


def test_a_seeds_stream_is_reproducible_and_never_meets_a_neighbours():
    a, b, again = (casn_marl.parallel_env(n_humans=2, human_policy=FAST) for _ in range(3))
    streams = []
    for env, seed in ((a, 7), (b, 8), (again, 7)):
        env.reset(seed=seed)
        streams.append([env.episode_seed] + [(env.reset(), env.episode_seed)[1] for _ in range(5)])
    assert streams[0] == [7 + k * SEED_STREAM_STRIDE for k in range(6)]
    assert streams[2] == streams[0]  # the stream is a pure function of its seed
    assert not set(streams[0]) & set(streams[1])
    again.reset(seed=7)
    assert again.episode_seed == 7  # an explicit seed restarts its stream


def test_gym_env_continues_its_seeds_stream():
    env = gymnasium.make(casn_marl.gym_env.ENV_ID, n_humans=2, human_policy=FAST)
    env.reset(seed=1000)
    env.reset()
    assert env.unwrapped.episode_seed == 1000 + SEED_STREAM_STRIDE


# -- EnvCreator / ParallelEnv workers -------------------------------------------------------
@pytest.mark.slow
def test_parallel_env_workers_built_by_env_creator_play_their_own_crowds():
    from torchrl.envs import EnvCreator, ParallelEnv

    env = ParallelEnv(
        2, EnvCreator(lambda: CASNEnv(2, n_humans=3, max_humans=3, human_policy=FAST, **SHORT))
    )
    try:
        td = env.rollout(10, break_when_any_done=False)  # resets inside the rollout too
    finally:
        env.close()
    seeds = td["next", "robot", "info", "episode_seed"].reshape(2, 2, -1)
    workers_seeds = [set(seeds[w].reshape(-1).tolist()) for w in range(2)]
    assert not workers_seeds[0] & workers_seeds[1]
    first = td["robot", "observation", "workers"][:, :, 0]  # [worker, env, 1, N, k]
    assert not torch.equal(first[0], first[1])


def test_load_state_dict_checks_the_whole_state_before_changing_anything():
    env = CASNEnv(2, n_humans=3, max_humans=3, human_policy=FAST, seed=0)
    env.reset()
    state = env.state_dict()
    other = CASNEnv(2, n_humans=3, max_humans=3, human_policy=FAST, seed=5)
    other.reset()
    before = other.state_dict()
    partial = {k: v for k, v in state.items() if k != "episode_counter"}
    with pytest.raises(ValueError, match=r"missing key\(s\) \['episode_counter'\]"):
        other.load_state_dict(partial)
    other.load_state_dict(partial, strict=False)  # ignored whole: EnvCreator's template
    for k in ("episode_counter", "seed_base"):
        assert torch.equal(torch.as_tensor(other.state_dict()[k]), torch.as_tensor(before[k]))
    assert torch.equal(other.world.position, torch.as_tensor(before["world"]["position"]))
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['extra'\]"):
        other.load_state_dict({**state, "extra": 1})
    other.load_state_dict(state, strict=False)  # a whole state loads
    assert other.seed_base == 0 and torch.equal(other.world.position, env.world.position)


# -- flat observations ---------------------------------------------------------------------
def test_flat_pettingzoo_observations_are_the_dict_parts_concatenated():
    flat = casn_marl.parallel_env(n_humans=3, observation_mode="flat")
    named = casn_marl.parallel_env(n_humans=3)
    obs, _ = flat.reset(seed=3)
    ref, _ = named.reset(seed=3)
    for agent in flat.possible_agents:
        space = flat.observation_space(agent)
        assert isinstance(space, gymnasium.spaces.Box) and space.dtype == np.float32
        assert obs[agent].shape == space.shape and space.contains(obs[agent])
        parts = ROBOT_PARTS if agent == ROBOT else WORKER_PARTS
        expected = np.concatenate([np.asarray(ref[agent][p], np.float32).ravel() for p in parts])
        np.testing.assert_array_equal(obs[agent], expected)
    assert flat.observation_space(ROBOT).shape == (6 + 3 * 12,)
    assert flat.observation_space("worker_0").shape == (12 + 4 * 6,)
    obs, *_ = flat.step({ROBOT: 0})
    assert obs[ROBOT].dtype == np.float32


def test_flat_observations_through_the_aec_env_and_the_gym_id():
    aec = casn_marl.env(n_humans=2, observation_mode="flat")
    aec.reset(seed=0)
    assert aec.observe(ROBOT).shape == (6 + 2 * 12,)
    env = gymnasium.make(casn_marl.gym_env.ENV_ID, n_humans=2, observation_mode="flat")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == obs.shape == (30,)
    with pytest.raises(ValueError, match="observation_mode: expected 'dict' or 'flat'"):
        casn_marl.parallel_env(observation_mode="vector")


def test_flat_casn_env_specs_have_the_true_shape():
    env = CASNEnv(
        3, n_humans=3, max_humans=4, seed=0, human_policy=FAST, workers_as_agents=True,
        observation_mode="flat",
    )  # fmt: skip
    assert env.observation_spec["robot", "observation"].shape == (3, 1, 6 + 4 * 12)
    assert env.observation_spec["worker", "observation"].shape == (3, 4, 12 + 5 * 6)
    named = CASNEnv(3, n_humans=3, max_humans=4, seed=0, human_policy=FAST)
    td, ref = env.reset(), named.reset()
    check_env_specs(env)
    robot = ref["robot", "observation"]
    expected = torch.cat([robot[p].reshape(3, 1, -1).float() for p in ROBOT_PARTS], -1)
    assert torch.equal(td["robot", "observation"], expected)
    with pytest.raises(ValueError, match="observation_mode"):
        CASNEnv(1, observation_mode=None)


# -- float metrics, groups, rendering ------------------------------------------------------
def test_float_info_and_episode_entries_masks_stay_bool():
    env = CASNEnv(
        2, n_humans=3, max_humans=3, seed=0, human_policy=FAST, info_dtype=torch.float32,
        workers_as_agents=True, robot_policy="static", **SHORT,
    )  # fmt: skip
    td = env.rollout(10, break_when_any_done=False)
    for group in ("info", "episode"):
        entries = td["next", "robot", group]
        assert {v.dtype for v in entries.values()} == {torch.float32}
        assert {k: v.mean().item() for k, v in entries.items()}  # what MAPPO's logging does
    assert td["robot", "observation", "worker_mask"].dtype == torch.bool
    assert td["worker", "mask"].dtype == torch.bool
    # The seeds stay exact int64, beside the floats.
    seeds = td["next", "robot", "episode_seed"]
    assert seeds.dtype == torch.int64 and seeds[0, 0, 0] == 0
    ended = td["next", "done"][..., 0]
    assert (td["next", "robot", "episode", "steps"][ended] == 9).all()  # 8 steps + timeout
    default = CASNEnv(1, n_humans=2, max_humans=2, human_policy=FAST).reset()
    assert default["robot", "info", "success"].dtype == torch.bool
    with pytest.raises(ValueError, match="info_dtype"):
        CASNEnv(1, info_dtype=torch.int32)


def test_group_map_and_n_agents_follow_the_acting_groups():
    robot_only = CASNEnv(1, n_humans=2, max_humans=4, human_policy=FAST)
    assert robot_only.group_map == {"robot": ["robot_0"]} and robot_only.n_agents == 1
    both = CASNEnv(1, n_humans=2, max_humans=4, human_policy=FAST, workers_as_agents=True)
    assert both.group_map["worker"] == [f"worker_{i}" for i in range(4)]
    assert both.n_agents == 5
    workers = CASNEnv(
        1, n_humans=2, max_humans=4, human_policy=FAST, workers_as_agents=True,
        robot_policy="static",
    )  # fmt: skip
    assert list(workers.group_map) == ["worker"] and workers.n_agents == 4
    assert workers.action_keys == [("worker", "action")]
    assert workers.reward_key == ("worker", "reward")


def test_render_draws_env_0():
    env = CASNEnv(2, n_humans=3, max_humans=3, seed=0, human_policy=FAST)
    env.reset()
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (480, 480, 3)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3  # something is drawn


# -- a scripted robot ----------------------------------------------------------------------
def _worker_only(policy, **kwargs):
    return CASNEnv(
        2, n_humans=3, max_humans=3, seed=0, human_policy=FAST, workers_as_agents=True,
        robot_policy=policy, **SHORT, **kwargs,
    )  # fmt: skip


def test_scripted_robots_move_as_their_policy_says():
    from casn_marl.robot_policies import ORCARobot

    still = _worker_only("static")
    check_env_specs(still)
    td = still.rollout(5, policy=still.human_policy_module())
    start = td["robot", "observation", "robot_state"][:, :, 0, 0]  # distance to the goal
    assert torch.equal(start, start[:, :1].expand_as(start))  # it never moves

    orca = _worker_only("orca")
    assert orca.config.robot_action == "continuous"
    ref = casn_marl.world.CrowdWorld(orca.config, 2, human_policy=FAST)
    orca.reset_with_seeds([0, 1])
    ref.reset(torch.tensor([0, 1]))
    td = orca.reset_with_seeds([0, 1])
    td["worker", "action"] = ref.policy_actions()
    orca.step(td)
    ref.step(ORCARobot()(ref), ref.policy_actions())
    assert torch.equal(orca.world.robot_position, ref.robot_position)

    calls = []
    own = _worker_only(lambda world: calls.append(1) or torch.full((2,), 5))
    own.rollout(3, policy=own.human_policy_module())
    assert len(calls) == 3


def test_scripted_robot_errors_name_the_field():
    with pytest.raises(ValueError, match="robot_policy: a scripted robot needs workers_as_agents"):
        CASNEnv(1, robot_policy="orca")
    with pytest.raises(ValueError, match="robot_policy: unknown 'walk'"):
        _worker_only("walk")
    with pytest.raises(ValueError, match="robot_policy: 'orca' commands holonomic"):
        _worker_only("orca", kinematics="unicycle")
    bad = _worker_only(lambda world: torch.zeros(3))
    td = bad.reset()
    td["worker", "action"] = torch.zeros(2, 3, 2)
    with pytest.raises(ValueError, match=r"robot_policy: expected a tensor of shape \[2\]"):
        bad.step(td)


@pytest.mark.parametrize("validate", [True, False])
def test_a_missing_robot_action_names_the_key_and_the_fix(validate):
    env = CASNEnv(
        2, n_humans=3, max_humans=3, human_policy=FAST, workers_as_agents=True,
        validate_inputs=validate,
    )  # fmt: skip
    td = env.reset()
    td["worker", "action"] = torch.zeros(2, 3, 2)
    with pytest.raises(ValueError, match=r"\('robot', 'action'\): missing .* \(robot_policy="):
        env.step(td)


# -- PettingZoo conventions ----------------------------------------------------------------
def test_max_cycles_truncates_every_agent_after_n_steps():
    import types

    from pettingzoo.test import max_cycles_test

    far = dict(robot_start=(0.0, -9.0), robot_goal=(0.0, 9.0), human_policy=FAST)
    mod = types.SimpleNamespace(
        parallel_env=lambda max_cycles: casn_marl.parallel_env(max_cycles=max_cycles, **far),
        env=lambda max_cycles: casn_marl.env(max_cycles=max_cycles, **far),
    )
    max_cycles_test(mod)
    env = casn_marl.parallel_env(n_humans=2, max_cycles=3, **far)
    env.reset(seed=0)
    for _ in range(2):
        *_, trunc, _ = env.step({ROBOT: 0})
        assert not any(trunc.values())
    *_, trunc, _ = env.step({ROBOT: 0})
    assert all(trunc.values()) and env.agents == []
    with pytest.raises(ValueError, match="max_cycles: expected an int >= 1"):
        casn_marl.parallel_env(max_cycles=0)


# -- starting from a given crowd -----------------------------------------------------------
CROWD = {
    "robot": {"position": [0.0, -4.0], "goal": [0.0, 4.0], "v_pref": 1.0, "radius": 0.3},
    "workers": [
        {"position": [1.0, 0.0], "goal": [-1.0, 0.0], "type": "in_activity"},
        {"position": [-2.0, 1.0], "goal": [2.0, 1.0], "v_pref": 0.5, "radius": 0.25},
    ],
}
LONE = {"robot": {"position": [1.0, -3.0], "goal": [1.0, 3.0], "radius": 0.2}, "workers": []}


def test_pettingzoo_reset_plays_the_given_crowd():
    env = casn_marl.parallel_env(n_humans=3)
    env.reset(seed=3, options={"crowd": {**CROWD, "robot": {**CROWD["robot"], "radius": 0.2}}})
    w = env.world
    assert w.robot_radius[0].item() == pytest.approx(0.2)
    assert env.agents == [ROBOT, "worker_0", "worker_1"] and env.episode_seed == 3
    assert w.position[0, :2].tolist() == [[1.0, 0.0], [-2.0, 1.0]]
    assert w.goal[0, :2].tolist() == [[-1.0, 0.0], [2.0, 1.0]]
    assert w.v_pref[0, 1].item() == 0.5 and w.radius[0, 1].item() == 0.25
    assert w.worker_type[0, 0].item() == 2
    assert w.robot_position[0].tolist() == [0.0, -4.0]
    env.reset(seed=3)  # a sampled crowd again, with the config's robot
    assert len(env.agents) == 4
    assert w.robot_radius[0].item() == pytest.approx(env.config.robot_radius)
    with pytest.warns(UserWarning, match=r"options: ignored key\(s\) \['crowds'\]"):
        env.reset(seed=3, options={"crowds": CROWD})  # a typo: warned, the crowd not played
    assert len(env.agents) == 4 and w.position[0, 0].tolist() != [1.0, 0.0]


def test_casn_env_and_world_reset_with_crowds():
    env = CASNEnv(2, n_humans=3, max_humans=3, seed=0, human_policy=FAST)
    td = env.reset_with_crowds([CROWD, LONE], env_ids=[1, 0])  # crowd i goes to env_ids[i]
    assert env.world.robot_position.tolist() == [[1.0, -3.0], [0.0, -4.0]]
    assert env.world.robot_radius.tolist() == pytest.approx([0.2, 0.3])
    assert td["curriculum", "n_humans"].tolist() == [0, 2]
    assert td["robot", "info", "episode_seed"][:, 0].tolist() == [0, 1]  # automatic seeds
    td = env.reset_with_crowds([LONE], env_ids=[1], seeds=[77])
    assert env.world.seed.tolist() == [0, 77] and env.world.active[0].sum() == 0
    world = casn_marl.world.CrowdWorld(env.config, 1, human_policy=FAST)
    world.reset_with_crowds([CROWD], [5])
    assert torch.equal(world.position[0], env.world.position.new_tensor([[1, 0], [-2, 1], [0, 0]]))


@pytest.mark.parametrize(
    "crowd, message",
    [
        ({"workers": []}, r"crowds\[1\]: missing field\(s\) \['robot'\]"),
        (
            {**LONE, "robot": {"position": [0, "a"], "goal": [0, 1]}},
            r"crowds\[1\]\.robot\.position",
        ),
        ({**LONE, "robot": {**LONE["robot"], "v_pref": -1}}, r"crowds\[1\]\.robot\.v_pref: .* > 0"),
        ({**LONE, "workers": [{"position": [0, 0]}]}, r"crowds\[1\]\.workers\[0\]: missing .*goal"),
        (
            {**LONE, "workers": [{"position": [0, 0], "goal": [1, 1], "type": "boss"}]},
            r"crowds\[1\]\.workers\[0\]\.type: expected one of",
        ),
        ({**LONE, "workers": [CROWD["workers"][0]] * 4}, r"crowds\[1\]\.workers: 4 workers"),
        ({**LONE, "colour": 1}, r"crowds\[1\]: unknown field\(s\) \['colour'\]"),
    ],
)
def test_bad_crowds_are_refused_naming_the_index_and_field(crowd, message):
    env = CASNEnv(2, n_humans=3, max_humans=3, seed=0, human_policy=FAST)
    env.reset()
    before = env.world.position.clone()
    with pytest.raises(ValueError, match=message):
        env.reset_with_crowds([CROWD, crowd])
    assert torch.equal(env.world.position, before)  # nothing changed
    assert env.state_dict()["episode_counter"].tolist() == [1, 1]


def test_casn_evaluate_crowds_writes_one_line_per_crowd(tmp_path, capsys):
    import json

    from casn_marl.cli import main

    crowds = tmp_path / "crowds.json"
    blocked = {**LONE, "workers": [{"position": [1.0, -3.1], "goal": [1.0, -3.1]}]}
    crowds.write_text(json.dumps([LONE, blocked, CROWD]))
    out = tmp_path / "out.jsonl"
    code = main(
        ["evaluate", "--policy", "orca", "--crowds", str(crowds), "--per-episode", str(out),
         "--json"]
    )  # fmt: skip
    assert code == 0
    summary = json.loads(capsys.readouterr().out)  # --json without a path: stdout
    assert summary["episodes"] == 3
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["seed"] for r in lines] == [1000, 1001, 1002]
    assert lines[0]["outcome"] == "success" and lines[0]["nav_time"] == pytest.approx(
        0.25 * lines[0]["steps"]
    )
    assert lines[0]["violation_steps_small"] == 0
    assert lines[1]["outcome"] == "collision"  # the worker overlaps the robot at the start
    assert {"violation_steps_medium", "violation_steps_large"} <= set(lines[2])
    assert main(["evaluate", "--crowds", str(tmp_path / "missing.json")]) == 2
    assert main(["evaluate", "--per-episode", str(out)]) == 2
