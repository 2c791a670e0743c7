"""Client code runs on the envs unmodified (continued): CleanRL with only the
env id changed, float infos and a global state in the PettingZoo view, CrowdNav's
"mixed" scenario, a float64 PettingZoo world."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import torch

import casn_marl
from casn_marl.gym_env import ENV_ID, FLAT_ENV_ID
from casn_marl.pettingzoo_env import ROBOT
from casn_marl.torchrl import CASNEnv

FAST = "linear"  # a cheap human policy where the test is not about the crowd's motion
SHORT = dict(time_limit=3.0)  # 8 steps an episode


# -- CleanRL: only the env id changes ------------------------------------------------------
def _make_env(env_id, idx, capture_video=False, run_name=""):
    """CleanRL ppo.py's ``make_env``, as it is written there (no casn-marl keyword)."""

    def thunk():
        env = gymnasium.make(env_id, render_mode="rgb_array" if capture_video else None)
        return gymnasium.wrappers.RecordEpisodeStatistics(env)

    return thunk


def test_cleanrl_sync_vector_env_runs_on_the_flat_id_alone():
    envs = gymnasium.vector.SyncVectorEnv([_make_env(FLAT_ENV_ID, i) for i in range(2)])
    assert isinstance(envs.single_action_space, gymnasium.spaces.Discrete)  # ppo.py asserts
    space = envs.single_observation_space
    assert isinstance(space, gymnasium.spaces.Box) and space.dtype == np.float32
    assert space.shape == (6 + 5 * 12,)  # 1-D: np.array(shape).prod() is the MLP's input
    n_obs = int(np.array(space.shape).prod())
    net = torch.nn.Linear(n_obs, envs.single_action_space.n)
    obs, _ = envs.reset(seed=1)
    assert obs.shape == (2, n_obs) and obs.dtype == np.float32
    actions = net(torch.as_tensor(obs)).argmax(-1).numpy()
    obs, reward, terminated, truncated, infos = envs.step(actions)
    assert obs.shape == (2, n_obs) and reward.shape == terminated.shape == (2,)
    assert [e.unwrapped.episode_seed for e in envs.envs] == [1, 2]
    envs.close()
    # The flat id is the plain id with observation_mode="flat"; the keyword still works.
    plain = gymnasium.make(ENV_ID, observation_mode="flat").reset(seed=4)[0]
    flat = gymnasium.make(FLAT_ENV_ID).reset(seed=4)[0]
    np.testing.assert_array_equal(plain, flat)
    assert isinstance(gymnasium.make(FLAT_ENV_ID, observation_mode="dict").observation_space,
                      gymnasium.spaces.Dict)  # fmt: skip
    assert isinstance(gymnasium.make(ENV_ID).observation_space, gymnasium.spaces.Dict)


# -- float metrics in the PettingZoo view --------------------------------------------------
def test_pettingzoo_info_dtype_makes_every_info_entry_a_float():
    plain = casn_marl.parallel_env(n_humans=2, human_policy=FAST, **SHORT)
    floats = casn_marl.parallel_env(
        n_humans=2, human_policy=FAST, info_dtype=torch.float32, **SHORT
    )
    obs, ref = plain.reset(seed=5)
    obs_f, got = floats.reset(seed=5)
    assert obs_f[ROBOT]["worker_mask"].dtype == np.int8  # masks stay 0/1
    for _ in range(20):
        for agent in got:
            assert got[agent].keys() == ref[agent].keys()
            for key, value in got[agent].items():
                assert type(value) is np.float32, (agent, key, type(value))
                assert value == np.float32(ref[agent][key])  # flags 0/1, event as its code
        assert type(ref[ROBOT]["success"]) is np.bool_ and type(ref[ROBOT]["event"]) is np.int64
        if not plain.agents:
            break
        *_, ref = plain.step({ROBOT: 0})
        *_, got = floats.step({ROBOT: 0})
    assert not plain.agents and got[ROBOT]["timeout"] == np.float32(1.0)  # stood still
    doubles = casn_marl.parallel_env(n_humans=2, human_policy=FAST, info_dtype=torch.float64)
    assert all(type(v) is np.float64 for v in doubles.reset(seed=5)[1]["worker_1"].values())
    with pytest.raises(ValueError, match="info_dtype: expected None, torch.float32"):
        casn_marl.parallel_env(info_dtype=torch.int64)


def test_gym_vector_infos_are_float_with_info_dtype():
    envs = gymnasium.make_vec(
        FLAT_ENV_ID, num_envs=2, vectorization_mode="sync", n_humans=2, human_policy=FAST,
        info_dtype=torch.float32,
    )  # fmt: skip
    envs.reset(seed=0)
    *_, infos = envs.step(np.zeros(2, dtype=np.int64))
    for key in ("success", "collision", "event", "violation_small", "min_separation"):
        assert infos[key].dtype == np.float32 and infos[key].shape == (2,), key
    envs.close()


# -- the global state ----------------------------------------------------------------------
def test_state_passes_pettingzoos_state_test_and_holds_every_agent():
    import warnings

    from pettingzoo.test import state_test

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        state_test(
            casn_marl.env(n_humans=3, human_policy=FAST, **SHORT),
            casn_marl.parallel_env(n_humans=3, human_policy=FAST, **SHORT),
        )
    bad = [
        str(w.message)
        for w in caught
        if "State" in str(w.message) and "space" not in str(w.message)
    ]
    assert not bad  # no inf/NaN, one shape, not all zeros, a NumPy array
    env = casn_marl.parallel_env(n_humans=(1, 3), max_humans=3, human_policy=FAST)
    with pytest.raises(RuntimeError, match=r"state\(\) before reset\(\)"):
        env.state()
    assert env.state_space.shape == (4 * 14,) and env.state_space.dtype == np.float32
    for seed in range(6):
        env.reset(seed=seed)
        if len(env.agents) < 4:
            break
    env.step({ROBOT: 3})
    w, state = env.world, env.state()
    assert env.state_space.contains(state)
    rows = state.reshape(4, 14)
    np.testing.assert_array_equal(rows[0, :9], torch.cat(
        [w.robot_position[0], w.robot_velocity[0], w.robot_goal[0], w.robot_radius[:1],
         w.robot_v_pref[:1], w.robot_heading[:1]]).numpy())  # fmt: skip
    assert rows[0, 9:].tolist() == [0, 0, 0, 0, 1]  # no type, no zone, present
    n = len(env.agents) - 1
    assert n < 3 and not rows[1 + n :].any()  # absent slots are zero rows
    np.testing.assert_array_equal(rows[1 : 1 + n, 0:2], w.position[0, :n].numpy())
    np.testing.assert_array_equal(rows[1 : 1 + n, 4:6], w.goal[0, :n].numpy())
    types = w.worker_type[0, :n]
    np.testing.assert_array_equal(rows[1 : 1 + n, 9:12].argmax(1), types.numpy())
    np.testing.assert_allclose(rows[1 : 1 + n, 12], w.zones[types].numpy())
    assert (rows[1 : 1 + n, 13] == 1).all()


# -- a float64 world -----------------------------------------------------------------------
def test_float64_pettingzoo_episode_matches_a_float64_casn_env():
    f64 = torch.float64
    env = casn_marl.parallel_env(n_humans=4, dtype=f64, observation_mode="flat", **SHORT)
    ref = CASNEnv(1, n_humans=4, max_humans=4, seed=11, dtype=f64, **SHORT)
    obs, _ = env.reset(seed=11)
    td = ref.reset()
    assert obs[ROBOT].dtype == np.float64 and env.observation_space(ROBOT).dtype == np.float64
    assert env.state().dtype == np.float64 and env.world.position.dtype == f64
    actions = [40, 41, 12, 77, 5, 30, 30, 60, 1, 2]
    for step, a in enumerate(actions):
        assert torch.equal(env.world.position, ref.world.position), step
        assert torch.equal(env.world.robot_position, ref.world.robot_position), step
        _, rewards, terminated, truncated, _ = env.step({ROBOT: a})
        td = ref.step(td.set(("robot", "action"), torch.tensor([[a]])))["next"]
        assert rewards[ROBOT] == td["robot", "reward"].item(), step  # float64: bit for bit
        assert terminated[ROBOT] == td["robot", "terminated"].item()
        if terminated[ROBOT] or truncated[ROBOT]:
            break
    assert step >= 7  # the episode ran to its end together
    with pytest.raises(ValueError, match="dtype: expected torch.float32 or torch.float64"):
        casn_marl.parallel_env(dtype=torch.float16)


# -- CrowdNav's "mixed" scenario -----------------------------------------------------------
def test_mixed_scenario_follows_crowdnavs_rule():
    from casn_marl.config import CrowdConfig
    from casn_marl.scenarios import (
        MIXED_DYNAMIC_COUNTS,
        MIXED_STATIC_COUNTS,
        MIXED_STATIC_PROBABILITY,
        sample_crowd,
    )

    config = CrowdConfig(scenario="mixed")  # n_humans=5: five slots
    e = 4000
    crowd = sample_crowd(config, torch.arange(e))
    count = crowd.active.sum(1)
    still = (crowd.static | ~crowd.active).all(1)  # a static episode (0 workers: static)
    assert not (crowd.static & ~crowd.active).any()
    # Every (static?, count) share is CrowdNav's, within 4 standard deviations.
    for is_still, table, p in ((True, MIXED_STATIC_COUNTS, MIXED_STATIC_PROBABILITY),
                               (False, MIXED_DYNAMIC_COUNTS, 1 - MIXED_STATIC_PROBABILITY)):  # fmt: skip
        for k, q in enumerate(table):
            expected = p * q
            share = ((still == is_still) & (count == k)).float().mean().item()
            assert abs(share - expected) <= 4 * (expected * (1 - expected) / e) ** 0.5 + 1e-9
    # Static workers stand in the 4 m x 8 m area, goal = start, clear of the robot's start.
    at = crowd.active & still[:, None]
    pos = crowd.position[at]
    assert torch.equal(crowd.goal[at], pos)
    assert (pos[:, 0].abs() <= 2).all() and (pos[:, 1].abs() <= 4).all()
    robot = torch.tensor(config.robot_start)
    assert ((pos - robot).norm(dim=-1) >= 0.3 + 0.3 + 0.2 - 1e-6).all()
    # Dynamic: two circle crossers (goal = -start, on the 4 m circle up to the noise),
    # then square crossers (start and goal on opposite sides of x = 0).
    dyn = crowd.active & ~still[:, None]
    circle, square = dyn.clone(), dyn.clone()
    circle[:, 2:], square[:, :2] = False, False
    assert torch.equal(crowd.goal[circle], -crowd.position[circle])
    radius = crowd.position[circle].norm(dim=-1)
    assert ((radius - 4).abs() <= 0.5 * 2**0.5 + 1e-6).all()
    s, g = crowd.position[square], crowd.goal[square]
    assert (s[:, 0] * g[:, 0] <= 0).all() and (s.abs() <= 5).all() and (g.abs() <= 5).all()
    assert not crowd.static[dyn].any()
    # Starts keep CrowdNav's spacing from each other in every episode.
    gap = (crowd.position[:, :, None] - crowd.position[:, None]).norm(dim=-1)
    pairs = crowd.active[:, :, None] & crowd.active[:, None] & ~torch.eye(5, dtype=torch.bool)
    assert (gap[pairs] >= 0.8 - 1e-5).all()


def test_mixed_scenario_is_a_pure_function_of_the_seed_and_runs_in_the_views():
    from casn_marl.config import CrowdConfig
    from casn_marl.scenarios import sample_crowd

    config = CrowdConfig(scenario="mixed")
    a = sample_crowd(config, torch.arange(200))
    b = sample_crowd(config, torch.arange(200).flip(0)[::3].contiguous())  # other batch
    for field in ("position", "goal", "active", "static", "worker_type"):
        assert torch.equal(getattr(a, field)[torch.arange(200).flip(0)[::3]], getattr(b, field))
    other = sample_crowd(config, torch.arange(200, 400))
    assert not torch.equal(a.position, other.position)
    env = casn_marl.parallel_env(scenario="mixed", human_policy="orca")
    sizes = set()
    for seed in range(30):
        env.reset(seed=seed)
        sizes.add(len(env.agents) - 1)
        w = env.world
        if w.static[0].any():
            before = w.position.clone()
            env.step({ROBOT: 0})
            assert torch.equal(w.position[w.static], before[w.static])  # they stand still
    assert len(sizes) >= 3  # the count is the scenario's, not n_humans'
    with pytest.raises(ValueError, match="max_humans: scenario 'mixed' draws up to 5"):
        CrowdConfig(scenario="mixed", n_humans=3)
    with pytest.raises(ValueError, match="n_humans: scenario 'mixed' draws each episode"):
        sample_crowd(config, torch.arange(3), torch.tensor([2, 2, 2]))


# -- TorchRL's mappo_ippo.py and multi-agent PPO tutorial: what they read from the env ----
def _mappo_env(num_envs=4, max_steps=6, **kwargs):
    """The env as docs/mappo.md tells a user of TorchRL's MAPPO script to build it."""
    options = dict(
        device="cpu",
        seed=0,
        workers_as_agents=True,
        robot_policy="orca",
        observation_mode="flat",
        info_dtype=torch.float32,
        n_humans=3,
        max_humans=3,
        human_policy=FAST,
    )
    return CASNEnv(num_envs=num_envs, max_steps=max_steps, **{**options, **kwargs})


def test_mappo_script_finds_every_key_and_shape_it_reads():
    from torchrl.envs import RewardSum, TransformedEnv

    from casn_marl.observations import worker_flat_dim

    base = _mappo_env()
    assert base.group_map == {"worker": ["worker_0", "worker_1", "worker_2"]}
    assert base.n_agents == 3
    assert base.observation_spec["worker", "observation"].shape == (
        4,
        3,
        worker_flat_dim(base.config),
    )
    assert base.action_key == ("worker", "action") and base.reward_key == ("worker", "reward")
    space = base.full_action_spec_unbatched[("worker", "action")].space
    assert space.low.shape == space.high.shape == (3, 2)
    assert {("worker", "done"), ("worker", "terminated")} <= set(base.done_keys)
    env = TransformedEnv(
        base, RewardSum(in_keys=[base.reward_key], out_keys=[("worker", "episode_reward")])
    )
    data = env.rollout(8, break_when_any_done=False)  # past max_steps: autoreset inside
    # The loss keys and its value estimator: group dones of the reward's shape.
    reward_shape = data["next", "worker", "reward"].shape
    assert reward_shape == (4, 8, 3, 1)
    for key in ("done", "terminated"):
        group = data["next", "worker", key]
        assert group.shape == reward_shape and group.dtype == torch.bool
        # Per-agent: a worker is done where the env is, and alone at its goal.
        shared = data["next", key].unsqueeze(-1).expand(reward_shape)
        assert bool((group | ~shared).all())
    # utils/logging.py: the mean of every ("worker", "info") entry, read at the root: the
    # env's infos as each worker sees them, and each worker's own events.
    info = data["worker", "info"]
    own = {"at_goal", "arrived", "collision_worker", "collision_robot", "ended"}
    assert set(info.keys()) == set(data["robot", "info"].keys()) | own
    for key, value in info.items():
        assert value.dtype == torch.float32, key
        value.mean().item()
        if key in own:
            continue
        robot = data["robot", "info", key]
        assert torch.equal(value, robot.expand(*robot.shape[:2], 3, *robot.shape[3:])), key
    # ... and episode rewards where the shared done is set (max_steps ended some).
    done = data["next", "done"]
    assert done.any()
    episode_reward = data["next", "worker", "episode_reward"].mean(-2)[done]
    assert episode_reward.numel() == int(done.sum())


def test_max_steps_truncates_every_episode_like_vmas():
    env = _mappo_env(num_envs=2, max_steps=5, robot_policy="static")
    assert env.max_steps == 5
    data = env.rollout(20, break_when_any_done=True)
    assert data.shape == (2, 5)
    last = data["next", "robot", "info"][:, -1]
    assert data["next", "truncated"][:, -1].all() and last["timeout"].eq(1).all()
    assert not data["next", "done"][:, :-1].any()
    # CrowdNav's timeout still applies above it; time_limit stays as it was.
    assert _mappo_env(max_steps=100).max_steps == 97
    assert _mappo_env(max_steps=100).config.time_limit == 25.0
    for bad in (1, 2.5, True, "5"):
        with pytest.raises(ValueError, match="max_steps"):
            _mappo_env(max_steps=bad)


def test_render_takes_vmas_keywords():
    env = _mappo_env(num_envs=2)
    env.reset()
    frame = env.render(mode="rgb_array", agent_index_focus=None)  # mappo_ippo.py's call
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[-1] == 3
    assert env.render(env_index=1).shape == frame.shape
    for kwargs, key in [
        ({"mode": "human"}, "mode"),
        ({"agent_index_focus": 0}, "agent_index_focus"),
        ({"env_index": 2}, "env_index"),
    ]:
        with pytest.raises(ValueError, match=key):
            env.render(**kwargs)


# -- SuperSuit in the multi-agent mode: black_death_v3 --------------------------------------
def test_supersuit_multi_agent_mode_needs_black_death_and_runs_with_it():
    """Workers leave ``env.agents`` at their goal, which SuperSuit's Markov vector env
    refuses; ``black_death_v3`` keeps their rows (zero observations) until the episode
    ends, as docs/marl.md says."""
    ss = pytest.importorskip("supersuit")

    def parallel():
        return ss.pad_observations_v0(
            casn_marl.parallel_env(
                n_humans=3,
                observation_mode="flat",
                robot_action="continuous",
                workers_as_agents=True,
                human_policy=FAST,
            )
        )

    def walk(vec):
        """Step each worker toward its goal until the episode ends: workers finished."""
        obs, _ = vec.reset(seed=0)
        assert obs.shape == (4, 6 + 3 * 12)  # robot + 3 workers, at the robot's length
        finished = 0
        for _ in range(60):
            # Each worker's flat row starts px, py, vx, vy, gx, gy: walk to the goal.
            actions = (obs[:, 4:6] - obs[:, 0:2]).astype(np.float32)
            obs, _, terminations, truncations, _ = vec.step(actions)
            finished += int(terminations[1:].sum())
            if truncations.any() or terminations[0]:
                break
        vec.close()
        return finished

    with pytest.raises(AssertionError, match="black_death"):
        walk(ss.pettingzoo_env_to_vec_env_v1(parallel()))
    # Some worker reached its goal, and the vector env went on.
    assert walk(ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(parallel()))) >= 1


@pytest.mark.parametrize("workers_as_agents", [False, True])
def test_a_reset_repeats_the_outcomes_of_the_step_that_ended_the_episode(workers_as_agents):
    """The root infos a logger averages (TorchRL's multi-agent ``log_training`` reads
    ``("agents", "info")``, not ``("next", ...)``) hold every step's outcomes once: at an
    automatic reset they are those of the step that ended the episode."""
    from casn_marl.torchrl.env_state import CARRIED_INFO_KEYS, CARRIED_WORKER_EVENTS

    kw = dict(workers_as_agents=True, robot_policy="orca") if workers_as_agents else {}
    env = CASNEnv(num_envs=3, n_humans=3, seed=0, info_dtype=torch.float32, **SHORT, **kw)
    td = env.rollout(30, break_when_any_done=False)
    done = td["next", "done"][..., 0]
    assert 2 <= int(done[:, :-1].sum())  # automatic resets inside the rollout
    groups = [("robot", "info")] if not workers_as_agents else []
    if workers_as_agents:
        groups.append(("worker", "info"))
    for group in groups:
        names = CARRIED_INFO_KEYS if group[0] == "robot" else CARRIED_WORKER_EVENTS
        if group[0] == "worker":
            names = (*CARRIED_INFO_KEYS[:3], *names)  # the robot's, as every worker sees them
        root, nxt = td[group], td[("next", *group)]
        for name in names:
            assert torch.equal(root[name][:, 1:], nxt[name][:, :-1]), (group, name)
            assert not bool(root[name][:, 0].any())  # the first reset: no outcome yet
        if group[0] == "worker":  # each worker-episode ends once; the root sees each end
            assert root["ended"][:, 1:].sum() == nxt["ended"][:, :-1].sum() > 0
    # Where no episode ended the reset is the start's: min_separation is the new episode's.
    first = td["robot", "info", "min_separation"][:, 0] if not workers_as_agents else None
    if first is not None:
        assert bool((first > 0).all())
