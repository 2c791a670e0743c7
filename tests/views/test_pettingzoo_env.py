"""The PettingZoo view: API conformance, seeding, semantics, bad input, TorchRL."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import data_equivalence
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils.conversions import parallel_to_aec

import casn_marl
from casn_marl.metrics import Event
from casn_marl.pettingzoo_env import INFO_KEYS, ROBOT
from casn_marl.worker_types import WorkerType

# Dict observations are what the spec asks for; PettingZoo's checker prefers flat arrays.
pytestmark = [
    pytest.mark.filterwarnings("ignore:Observation is not a NumPy array"),
    pytest.mark.filterwarnings("ignore:Observation space for each agent probably"),
    pytest.mark.filterwarnings("ignore:Agents have different observation space sizes"),
    pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested"),
]

FAR = 20.0  # metres: a worker parked here takes no part in the step


def world_state(env) -> dict:
    """Every tensor of the world (and its episode sums) plus the view's own state, copied."""
    world = env.world
    state = {k: v.clone() for k, v in vars(world).items() if isinstance(v, torch.Tensor)}
    state.update(
        {
            f"episodes.{k}": v.clone()
            for k, v in vars(world.episodes).items()
            if isinstance(v, torch.Tensor)
        }
    )
    state["view.agents"] = list(env.agents)
    state["view.history"] = len(env._history)
    state["view.seed"] = env.episode_seed
    return state


def assert_same_state(before: dict, after: dict) -> None:
    assert before.keys() == after.keys()
    for key, value in before.items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, after[key]), key
        else:
            assert value == after[key], key


def park_workers(env, keep=()) -> None:
    """Move every worker except those in ``keep`` far away, at rest."""
    w = env.world
    for i in range(w.config.max_humans):
        if i not in keep:
            w.position[0, i] = torch.tensor([FAR + 2 * i, FAR])
            w.goal[0, i] = w.position[0, i] + torch.tensor([0.0, FAR])  # not reached
    w.velocity.zero_()


# -- PettingZoo's own tests --------------------------------------------------------------------
def test_parallel_api():
    parallel_api_test(casn_marl.parallel_env(), num_cycles=120)


def test_parallel_api_varying_crowd():
    parallel_api_test(casn_marl.parallel_env(n_humans=(2, 4)), num_cycles=60)


def test_aec_api():
    api_test(casn_marl.env(), num_cycles=60)
    api_test(parallel_to_aec(casn_marl.parallel_env(n_humans=(1, 3))), num_cycles=30)


def test_parallel_seed():
    parallel_seed_test(lambda: casn_marl.parallel_env())


def test_max_cycles():
    # Our horizon is time_limit; map max_cycles onto it (truncation at max_steps steps) and
    # start the robot far from the crowd so nothing ends the episode earlier.
    dt = 0.25
    kwargs = lambda m: dict(
        time_limit=m * dt, timeout_margin=dt, robot_start=(0.0, -9.0), robot_goal=(0.0, 9.0)
    )
    mod = types.SimpleNamespace(
        parallel_env=lambda max_cycles: casn_marl.parallel_env(**kwargs(max_cycles)),
        env=lambda max_cycles: casn_marl.env(**kwargs(max_cycles)),
    )
    assert casn_marl.parallel_env(**kwargs(4)).config.max_steps == 4
    max_cycles_test(mod)


# -- agents, spaces, config ------------------------------------------------------------------
def test_agents_and_spaces():
    env = casn_marl.parallel_env(n_humans=(2, 4))
    assert env.possible_agents == [ROBOT, "worker_0", "worker_1", "worker_2", "worker_3"]
    for agent in env.possible_agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
    assert env.action_space(ROBOT).n == casn_marl.N_ACTIONS == 81
    assert env.action_space("worker_0").shape == (2,)
    assert "self" not in env.observation_space(ROBOT).spaces
    counts = set()
    for seed in range(12):
        obs, infos = env.reset(seed=seed)
        counts.add(len(env.agents) - 1)
        assert env.agents == [ROBOT, *(f"worker_{i}" for i in range(len(env.agents) - 1))]
        assert set(obs) == set(infos) == set(env.agents)
        for agent in env.agents:
            space = env.observation_space(agent)
            assert space.contains(obs[agent]), agent
            for key, sub in space.spaces.items():
                assert obs[agent][key].dtype == sub.dtype, (agent, key)
            assert set(infos[agent]) >= set(INFO_KEYS)
        assert obs[ROBOT]["worker_mask"].sum() == len(env.agents) - 1
    assert counts == {2, 4}  # each reset draws its count from the seed
    with pytest.raises(ValueError, match="worker_9"):
        env.action_space("worker_9")


def test_unknown_config_field_is_named():
    with pytest.raises(ValueError, match="bogus_field"):
        casn_marl.parallel_env(bogus_field=1)
    with pytest.raises(ValueError, match="render_mode"):
        casn_marl.parallel_env(render_mode="ansi")


def test_robot_action_variants():
    cont = casn_marl.parallel_env(robot_action="continuous", robot_v_pref=0.8)
    space = cont.action_space(ROBOT)
    assert space.shape == (2,) and np.allclose(space.low, -0.8) and np.allclose(space.high, 0.8)
    cont.reset(seed=1)
    cont.step({ROBOT: np.array([0.0, 0.8], dtype=np.float32)})
    assert torch.allclose(cont.world.robot_position[0], torch.tensor([0.0, -4.0 + 0.2]))

    uni = casn_marl.parallel_env(kinematics="unicycle")
    assert uni.action_space(ROBOT).n == 81
    uni.reset(seed=1)
    uni.step({ROBOT: 80})  # the last row: full speed, rotation +pi/4
    assert torch.allclose(uni.world.robot_heading[0], torch.tensor(np.pi / 2 + np.pi / 4))

    hidden = casn_marl.parallel_env(observe_worker_type=False)
    obs, _ = hidden.reset(seed=0)
    assert obs[ROBOT]["workers"].shape == (5, 7)
    assert hidden.observation_space(ROBOT)["workers"].shape == (5, 7)


# -- seeding and determinism -------------------------------------------------------------------
def test_seed_stream():
    # Unseeded resets play the seed's stream S + k * 2**32 (not S + 1, which
    # replays the neighbouring seed's crowds).
    step = casn_marl.pettingzoo_env.SEED_STREAM_STRIDE
    env = casn_marl.parallel_env(human_policy="static")
    env.reset(seed=1000)
    assert env.episode_seed == 1000
    env.reset()
    assert env.episode_seed == 1000 + step
    first, _ = env.reset()
    assert env.episode_seed == 1000 + 2 * step
    fresh = casn_marl.parallel_env(human_policy="static")
    again, _ = fresh.reset(seed=1000 + 2 * step)  # the crowd is a pure function of the seed
    assert data_equivalence(first, again)
    fresh.reset()
    assert fresh.episode_seed == 1000 + 3 * step
    other = casn_marl.parallel_env(human_policy="static")
    other.reset()  # no seed yet: a random base
    base = other.episode_seed
    assert 0 <= base < 2**31
    other.reset()
    assert other.episode_seed == base + step
    with pytest.raises(ValueError, match="seed"):
        other.reset(seed=1.5)


def play(env, seed: int, rng: np.random.Generator, episodes: int = 2) -> list:
    """Whole episodes of random actions (some workers commanded): everything observed."""
    trace = []
    env.reset(seed=seed)
    for _ in range(episodes):
        while env.agents:
            actions = {ROBOT: int(rng.integers(81))}
            for agent in env.agents[1:]:
                if rng.random() < 0.3:
                    actions[agent] = rng.uniform(-1, 1, size=2).astype(np.float32)
            out = env.step(actions)
            trace.append((env.world.robot_position.clone(), env.world.position.clone(), out))
        env.reset()
    return trace


def test_episode_replay_is_deterministic():
    a = play(casn_marl.parallel_env(), 7, np.random.default_rng(3))
    b = play(casn_marl.parallel_env(), 7, np.random.default_rng(3))
    assert len(a) == len(b) > 2
    for (ra, pa, out_a), (rb, pb, out_b) in zip(a, b):
        assert torch.equal(ra, rb) and torch.equal(pa, pb)
        assert data_equivalence(out_a, out_b)


# -- workers: policy, overrides, human_policy=None -----------------------------------------------
def test_worker_action_overrides_policy():
    steered, free = casn_marl.parallel_env(), casn_marl.parallel_env()
    steered.reset(seed=11)
    free.reset(seed=11)
    start = steered.world.position[0].clone()
    steered.step({ROBOT: 0, "worker_0": np.array([0.5, 0.0], dtype=np.float32)})
    free.step({ROBOT: 0})
    moved = steered.world.position[0]
    assert torch.allclose(moved[0], start[0] + torch.tensor([0.5 * 0.25, 0.0]))
    assert not torch.allclose(free.world.position[0, 0], moved[0])
    # The others still follow ORCA, computed from the state at the start of the step.
    assert torch.equal(moved[1:], free.world.position[0, 1:])


def test_human_policy_none_needs_every_worker():
    env = casn_marl.parallel_env(n_humans=3, human_policy=None)
    env.reset(seed=0)
    before = world_state(env)
    with pytest.raises(ValueError, match=r"worker_1.*worker_2") as err:
        env.step({ROBOT: 0, "worker_0": [0.0, 0.0]})
    assert "worker_0" not in str(err.value).split("missing")[-1]
    assert_same_state(before, world_state(env))
    env.step({ROBOT: 0, **{f"worker_{i}": [0.1, 0.0] for i in range(3)}})


@pytest.mark.parametrize("policy", casn_marl.available_human_policies())
def test_each_human_policy_moves_the_views_workers_as_the_world_does(policy):
    # How each policy moves workers is tested in test_humans.py; here, that the view
    # passes it through: its workers' observations follow a bare world under that policy.
    env = casn_marl.parallel_env(n_humans=4, human_policy=policy)
    obs, _ = env.reset(seed=2)
    world = casn_marl.CrowdWorld(env.config, 1, human_policy=policy)
    world.reset(env.world.seed.clone())
    start = np.stack([obs[f"worker_{i}"]["own"][:2] for i in range(4)])
    for _ in range(3):
        obs, *_ = env.step({ROBOT: 5})
        world.step(torch.tensor([5]))
        own = np.stack([obs[f"worker_{i}"]["own"] for i in range(4)])
        np.testing.assert_array_equal(own[:, :4], world.worker_observation()["own"][0, :, :4])
    moved = np.abs(own[:, :2] - start).max()
    assert moved == 0 if policy == "static" else moved > 0.1


# -- rewards and episode ends ------------------------------------------------------------------
def test_collision_terminates_everyone():
    env = casn_marl.parallel_env(human_policy="static")
    env.reset(seed=0)
    park_workers(env, keep=(0,))
    env.world.position[0, 0] = env.world.robot_position[0] + torch.tensor([0.5, 0.0])
    agents = list(env.agents)
    _, rewards, terminations, truncations, infos = env.step({ROBOT: 0})
    assert rewards[ROBOT] == pytest.approx(-0.25)
    assert all(terminations[a] for a in agents) and not any(truncations.values())
    assert infos[ROBOT]["collision"] and infos[ROBOT]["event"] == Event.COLLISION
    assert env.agents == []


def test_success_reward():
    env = casn_marl.parallel_env(human_policy="static")
    env.reset(seed=0)
    park_workers(env)
    env.world.robot_position[0] = env.world.robot_goal[0] - torch.tensor([0.0, 0.2])
    _, rewards, terminations, _, infos = env.step({ROBOT: 0})
    assert rewards[ROBOT] == pytest.approx(1.0)
    assert all(terminations.values()) and infos[ROBOT]["event"] == Event.SUCCESS
    assert env.agents == []


def test_zone_violation_penalises_the_worst_worker():
    env = casn_marl.parallel_env(human_policy="static", discomfort_factor=0.5)
    env.reset(seed=0)
    park_workers(env, keep=(0, 1))
    w, robot = env.world, env.world.robot_position[0]
    # worker 0: in activity (zone 0.4) at separation 0.25; worker 1: load (0.3) at 0.2.
    w.worker_type[0, :2] = torch.tensor([WorkerType.IN_ACTIVITY, WorkerType.LOAD_CARRYING])
    w.position[0, 0] = robot + torch.tensor([0.25 + 0.6, 0.0])
    w.position[0, 1] = robot + torch.tensor([-(0.2 + 0.6), 0.0])
    _, rewards, terminations, truncations, infos = env.step({ROBOT: 0})
    f, dt = 0.5, 0.25
    assert rewards[ROBOT] == pytest.approx(min(f * (0.25 - 0.4), f * (0.2 - 0.3)) * dt, abs=1e-6)
    assert not any(terminations.values()) and not any(truncations.values())
    info = infos[ROBOT]
    assert info["violation_large"] and info["violation_medium"] and not info["violation_small"]
    assert info["violation_separation_large"] == pytest.approx(0.25, abs=1e-5)
    assert info["event"] == Event.VIOLATION
    assert infos["worker_0"]["separation"] == pytest.approx(0.25, abs=1e-5)
    assert len(env.agents) == 6


def test_timeout_truncates_everyone():
    env = casn_marl.parallel_env(time_limit=1.0, timeout_margin=0.5, robot_start=(0.0, -9.0))
    assert casn_marl.parallel_env().config.max_steps == 97  # CrowdNav: 24 s of 0.25 s steps
    env.reset(seed=0)
    for _ in range(2):
        _, _, terminations, truncations, _ = env.step({ROBOT: 0})
        assert not any(terminations.values()) and not any(truncations.values())
    agents = list(env.agents)
    _, rewards, terminations, truncations, infos = env.step({ROBOT: 0})
    assert all(truncations[a] for a in agents) and not any(terminations.values())
    assert rewards[ROBOT] == 0.0 and infos[ROBOT]["event"] == Event.TIMEOUT
    assert env.agents == []


def test_worker_goal_reward():
    env = casn_marl.parallel_env(human_policy="static", worker_goal_reward=2.0)
    env.reset(seed=0)
    park_workers(env, keep=(0,))
    env.world.position[0, 0] = env.world.goal[0, 0] + torch.tensor([0.1, 0.0])
    _, rewards, *_ = env.step({ROBOT: 0})
    assert rewards["worker_0"] == 2.0 and rewards["worker_1"] == 0.0


# -- bad input ---------------------------------------------------------------------------------
def test_step_before_reset():
    env = casn_marl.parallel_env()
    with pytest.raises(RuntimeError, match="reset"):
        env.step({ROBOT: 0})


@pytest.mark.parametrize(
    ("actions", "named"),
    [
        ({ROBOT: 0, "worker_7": [0.0, 0.0]}, "worker_7"),
        ({ROBOT: 0, "robot_1": 0}, "robot_1"),
        ({ROBOT: float("nan")}, ROBOT),
        ({ROBOT: 81}, "81"),
        ({ROBOT: -1}, "-1"),
        ({ROBOT: 2.5}, "2.5"),
        ({ROBOT: [1, 2]}, ROBOT),
        ({ROBOT: "left"}, ROBOT),
        ({ROBOT: 0, "worker_1": [np.inf, 0.0]}, "worker_1"),
        ({ROBOT: 0, "worker_2": [0.1, 0.2, 0.3]}, "worker_2"),
        ({"worker_0": [0.0, 0.0]}, ROBOT),
    ],
)
def test_bad_actions_are_named_and_change_nothing(actions, named):
    env = casn_marl.parallel_env()
    env.reset(seed=4)
    env.step({ROBOT: 3})
    before = world_state(env)
    with pytest.raises(ValueError) as err:
        env.step(actions)
    assert named in str(err.value)
    assert_same_state(before, world_state(env))


def test_continuous_action_of_wrong_shape():
    env = casn_marl.parallel_env(robot_action="continuous")
    env.reset(seed=0)
    before = world_state(env)
    for bad in ([0.1, 0.2, 0.3], 0.5, [[0.1, 0.2]], [np.nan, 0.0]):
        with pytest.raises(ValueError, match=ROBOT):
            env.step({ROBOT: bad})
        assert_same_state(before, world_state(env))


def test_actions_after_the_end_are_rejected():
    env = casn_marl.parallel_env(human_policy="static")
    env.reset(seed=0)
    park_workers(env)
    env.world.robot_position[0] = env.world.robot_goal[0]
    env.step({ROBOT: 0})
    before = world_state(env)
    with pytest.raises(ValueError, match="robot_0"):
        env.step({ROBOT: 0})
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    assert_same_state(before, world_state(env))


def test_absent_worker_is_rejected():
    env = casn_marl.parallel_env(n_humans=(2, 4))
    seed = next(s for s in range(50) if env.reset(seed=s) and len(env.agents) == 3)
    env.reset(seed=seed)
    before = world_state(env)
    with pytest.raises(ValueError, match="worker_3"):
        env.step({ROBOT: 0, "worker_3": [0.0, 0.0]})
    assert_same_state(before, world_state(env))


# -- fuzzing -----------------------------------------------------------------------------------
_valid_robot = st.integers(0, 80).map(lambda a: (a, True))
_invalid_robot = st.one_of(
    st.integers(81, 10**6),
    st.integers(-(10**6), -1),
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 0.5, "x", None, [0, 1]]),
).map(lambda a: (a, False))
_valid_worker = st.one_of(
    st.tuples(st.floats(-3, 3), st.floats(-3, 3)).map(
        lambda v: (np.array(v, dtype=np.float32), True)
    ),
    st.just((None, True)),  # None defers to the human policy
)
_invalid_worker = st.one_of(
    st.sampled_from([[np.nan, 0.0], [0.0, np.inf], [0.0], [0.0, 0.0, 0.0], "v", 1.0]),
).map(lambda a: (a, False))
_workers = ["worker_0", "worker_1", "worker_2", "worker_3"]


@st.composite
def tagged_actions(draw):
    """A valid action dict, often corrupted: ``name -> (action, valid value?)``."""
    tagged = {ROBOT: draw(_valid_robot)}
    for name in draw(st.sets(st.sampled_from(_workers))):
        tagged[name] = draw(_valid_worker)
    corruption = draw(st.sampled_from(["none", "none", "value", "swap", "name", "no_robot"]))
    name = draw(st.sampled_from(sorted(tagged)))
    if corruption == "value":
        tagged[name] = draw(_invalid_robot if name == ROBOT else _invalid_worker)
    elif corruption == "swap":  # a robot action for a worker, or the reverse
        tagged[name] = draw(_valid_worker if name == ROBOT else _valid_robot)
    elif corruption == "name":
        tagged[draw(st.sampled_from(["robot_1", "worker_9", "worker_", 3]))] = draw(_valid_worker)
    elif corruption == "no_robot":
        del tagged[ROBOT]
    return tagged


_FUZZ_ENV = casn_marl.parallel_env(n_humans=(3, 4))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**20), steps=st.lists(tagged_actions(), min_size=1, max_size=6))
def test_fuzz_step(seed, steps):
    env = _FUZZ_ENV
    env.reset(seed=seed)
    for tagged in steps:
        actions = {name: value for name, (value, _) in tagged.items()}
        live = set(env.agents)
        valid = (
            bool(live)
            and set(actions) <= live
            and ROBOT in actions
            and all(
                ok and ((name == ROBOT) == isinstance(v, int) or (name != ROBOT and v is None))
                for name, (v, ok) in tagged.items()
            )
        )
        before = world_state(env)
        event("valid" if valid else "invalid")
        if valid:
            env.step(actions)
            assert env.world.time[0] == pytest.approx(before["time"][0] + 0.25)
        else:
            with pytest.raises((ValueError, RuntimeError)):
                env.step(actions)
            assert_same_state(before, world_state(env))


# -- TorchRL -----------------------------------------------------------------------------------
def test_torchrl_pettingzoo_wrapper():
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(casn_marl.parallel_env(), use_mask=True, done_on_any=False)
    assert set(env.group_map) == {"robot", "worker"}
    assert env.group_map["worker"] == [f"worker_{i}" for i in range(5)]
    check_env_specs(env)
    td = env.rollout(20)
    assert td["next", "robot", "info", "min_separation"].shape == (len(td), 1)
    assert ("next", "worker", "info", "separation") in td.keys(True)
    assert td["robot", "observation", "workers"].shape[-2:] == (5, 11)


def test_torchrl_varying_crowd():
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(
        casn_marl.parallel_env(n_humans=(2, 4), pad_agents=True), use_mask=True, done_on_any=False
    )
    check_env_specs(env)
    td = env.rollout(40, break_when_any_done=False)
    mask = td["worker", "mask"]
    robot_mask = td["robot", "observation", "worker_mask"][:, 0].bool()
    assert torch.equal(mask, robot_mask)  # TorchRL's mask is the crowd's active slots
    assert {int(n) for n in mask.sum(-1)} <= {2, 4}


def test_a_workers_none_action_defers_to_the_policy_also_in_aec():
    env = casn_marl.parallel_env(n_humans=2)
    env.reset(seed=5)
    obs, *_ = env.step({ROBOT: 0, "worker_0": None, "worker_1": None})
    twin = casn_marl.parallel_env(n_humans=2)
    twin.reset(seed=5)
    obs2, *_ = twin.step({ROBOT: 0})
    assert np.array_equal(obs["worker_0"]["own"], obs2["worker_0"]["own"])
    aec = casn_marl.env(n_humans=2)
    aec.reset(seed=5)
    for agent in aec.agent_iter(max_iter=9):
        *_, terminated, truncated, _ = aec.last()
        aec.step(None if terminated or truncated or agent != ROBOT else 0)
