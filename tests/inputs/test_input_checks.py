"""Bad input raises a clear error before any state changes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from casn_marl.config import CrowdConfig
from casn_marl.world import CrowdWorld


def _crowd(seed: int) -> torch.Tensor:
    world = CrowdWorld(n_humans=5, batch_size=1)
    world.reset([seed])
    return torch.cat([world.position.flatten(), world.goal.flatten(), world.worker_type.flatten()])


def test_seeds_that_fold_to_the_same_32_bits_give_distinct_crowds():
    crowds = [_crowd(s) for s in (0, -1, 2**32 + 1, 2**32, -(2**63), 2**63 - 1)]
    for i in range(len(crowds)):
        for j in range(i):
            assert not torch.equal(crowds[i], crowds[j]), (i, j)


def test_seeds_below_2_32_keep_their_crowds():
    from casn_marl.rng import uniform

    # Values of the hash before the high word entered it (CrowdNav's test seeds unchanged).
    got = uniform(torch.tensor([0, 1, 5, 1000, 2**32 - 1]), 1).tolist()
    assert got == [0.33246368169784546, 0.3466615080833435, 0.43116700649261475,
                   0.39387351274490356, 0.05145001411437988]  # fmt: skip


# -- CrowdConfig ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field, value",
    [
        ("type_mix", (math.nan, 0.5, 0.5)),
        ("discomfort_factor", math.nan),
        ("discomfort_factor", (0.5, math.inf, 0.5)),
        ("humans_see_robot", "False"),
        ("randomize_attributes", 1),
        ("robot_start", (math.nan, 0.0)),
        ("robot_goal", "ab"),
        ("time_step", True),
        ("gamma", True),
        ("max_humans", True),
        ("zones", True),
        ("n_humans", 5.0),
        ("n_humans", "5"),
        ("success_reward", math.inf),
        ("collision_penalty", math.nan),
        ("worker_goal_reward", "1"),
        ("scenario", ["circle_crossing"]),
        ("max_neighbors", 2.0),
    ],
)
def test_crowd_config_refuses_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"^{field}: "):
        CrowdConfig(**{field: value})


def test_crowd_config_accepts_numpy_scalars_as_python_numbers():
    cfg = CrowdConfig(
        n_humans=np.int64(5),
        max_humans=np.int64(7),
        time_step=np.float32(0.25),
        humans_see_robot=np.bool_(True),
    )
    assert (cfg.n_humans, cfg.max_humans, cfg.time_step) == (5, 7, 0.25)
    assert type(cfg.n_humans) is int and type(cfg.time_step) is float
    assert cfg.humans_see_robot is True
    assert CrowdConfig(n_humans=np.array([5, 10])).human_counts == (5, 10)


# -- orca_velocities --------------------------------------------------------------------------
def _orca_args(b=2, n=3):
    torch.manual_seed(0)
    return dict(
        positions=torch.randn(b, n, 2) * 2,
        velocities=torch.randn(b, n, 2) * 0.5,
        pref_velocities=torch.randn(b, n, 2),
        radii=torch.full((b, n), 0.3),
        max_speeds=torch.ones(b, n),
        active=torch.ones(b, n, dtype=torch.bool),
    )


@pytest.mark.parametrize(
    "name", ["positions", "velocities", "pref_velocities", "radii", "max_speeds"]
)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_orca_refuses_non_finite_inputs_naming_the_argument(name, value):
    from casn_marl.orca import orca_velocities

    args = _orca_args()
    if args[name].dim() == 3:
        args[name][1, 2, 1] = value  # one component only
    else:
        args[name][1, 2] = value
    with pytest.raises(ValueError, match=rf"^{name}: expected finite .* at \[1, 2\]"):
        orca_velocities(**args, time_step=0.25)


@pytest.mark.parametrize("name", ["radii", "max_speeds"])
def test_orca_refuses_negative_radii_and_speeds(name):
    from casn_marl.orca import orca_velocities

    args = _orca_args()
    args[name][0, 1] = -0.1
    with pytest.raises(ValueError, match=rf"^{name}: expected finite values >= 0 .*-0\.1"):
        orca_velocities(**args, time_step=0.25)


def test_orca_ignores_whatever_inactive_slots_hold():
    from casn_marl.orca import orca_velocities

    args = _orca_args()
    args["active"][0, 1] = False
    expected = orca_velocities(**args, time_step=0.25)
    for name in ("positions", "velocities", "pref_velocities", "radii", "max_speeds"):
        args[name][0, 1] = math.nan
    args["radii"][0, 1] = -1.0
    assert torch.equal(orca_velocities(**args, time_step=0.25), expected)


# -- curricula --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "n_humans, max_humans, message",
    [
        ({"min": 0, "max": 10**12}, 10, r"n_humans: 1000000000000 exceeds max_humans=10"),
        ({"min": 0, "max": 20_000_000}, 10, r"n_humans: 20000000 exceeds max_humans=10"),
        ({"min": 0, "max": 10**12}, None, r"n_humans: \{min = 0, max = 1000000000000\} spans"),
        ({"min": -(10**12), "max": 3}, None, r"n_humans: expected non-negative .* min = -"),
    ],
)
def test_curriculum_range_bounds_are_checked_before_expanding(n_humans, max_humans, message):
    import time

    from casn_marl.curriculum import DensityCurriculum

    data = {"stage": [{"n_humans": n_humans}]}
    start = time.perf_counter()
    with pytest.raises(ValueError, match=message):
        DensityCurriculum.from_dict(data, max_humans=max_humans)
    assert time.perf_counter() - start < 1.0


# -- PettingZoo view: float32 overflow ---------------------------------------------------------
@pytest.mark.parametrize("value", [[1e39, 0.0], [1.85e19, 0.0], [3e19, -3e19], [-1e300, 1e300]])
def test_pettingzoo_huge_worker_velocity_is_capped_along_its_direction(value):
    import casn_marl

    env = casn_marl.parallel_env(n_humans=2)
    env.reset(seed=3)
    env.step({"robot_0": 0, "worker_0": value})
    w = env.world
    v = w.velocity[0, 0].double()
    expected = torch.tensor(value, dtype=torch.float64)
    expected = expected / float(np.hypot(*value)) * float(w.v_pref[0, 0])
    assert torch.allclose(v, expected, atol=1e-6), (v, expected)
    assert bool(w.position.isfinite().all()) and bool(w.velocity.isfinite().all())


@pytest.mark.parametrize("kinematics", ["holonomic", "unicycle"])
def test_pettingzoo_huge_continuous_robot_action_is_capped(kinematics):
    import casn_marl

    env = casn_marl.parallel_env(n_humans=2, robot_action="continuous", kinematics=kinematics)
    env.reset(seed=3)
    env.step({"robot_0": [1e39, 1e39]})
    v = env.world.robot_velocity[0]
    assert bool(v.isfinite().all())
    assert float(v.norm()) == pytest.approx(env.config.robot_v_pref, rel=1e-5)


# -- CASNEnv ------------------------------------------------------------------------------------
def _env_state(env) -> dict[str, torch.Tensor]:
    state = {k: v.clone() for k, v in env.world.state_dict().items()}
    state["episode_counter"] = env.state_dict()["episode_counter"]
    state["seed_base"] = torch.tensor(env.seed_base)
    return state


def _assert_same_state(before, after):
    for k in before:
        assert torch.equal(before[k], after[k]), k


def _casn_env(**kw):
    from casn_marl.torchrl import CASNEnv

    kw = dict(num_envs=4, n_humans=3, max_humans=3, seed=0, **kw)
    env = CASNEnv(**kw)
    return env, env.reset()


@pytest.mark.parametrize(
    "action, message",
    [
        (torch.full((4, 1), -1), r"env 0: expected an index in \[0, 81\), got -1"),
        (torch.tensor([[0], [1], [81], [2]]), r"env 2: expected an index in \[0, 81\), got 81"),
        (torch.full((4, 1), 3.7), r"expected integer indices .* torch.float32"),
        (torch.full((4, 1), math.nan), r"expected integer indices .* torch.float32"),
        (torch.ones(4, 1, dtype=torch.bool), r"expected a real number dtype, got torch.bool"),
        (torch.ones(4, 1, dtype=torch.complex64), r"expected a real number dtype"),
        (None, r"missing"),
    ],
)
def test_casn_env_refuses_bad_discrete_actions_before_any_change(action, message):
    env, td = _casn_env()
    if action is not None:
        td.set(("robot", "action"), action)
    before = _env_state(env)
    with pytest.raises(ValueError, match=r"^\('robot', 'action'\): " + message):
        env.step(td)
    _assert_same_state(before, _env_state(env))


def test_casn_env_refuses_actions_on_another_device():
    env, td = _casn_env()
    td.set(("robot", "action"), torch.zeros(4, 1, dtype=torch.int64))
    before = _env_state(env)
    with pytest.raises(ValueError, match=r"robot', 'action'\): expected a tensor on cpu"):
        env.step(td.to("meta"))
    _assert_same_state(before, _env_state(env))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("key", ["robot", "worker"])
def test_casn_env_refuses_non_finite_velocities_naming_the_env(bad, key):
    env, td = _casn_env(
        robot_action="continuous", workers_as_agents=True, human_policy="social_force"
    )
    robot, worker = torch.zeros(4, 1, 2), torch.zeros(4, 3, 2)
    (robot if key == "robot" else worker)[1, 0, 1] = bad
    td.set(("robot", "action"), robot)
    td.set(("worker", "action"), worker)
    before = _env_state(env)
    with pytest.raises(ValueError, match=rf"^\('{key}', 'action'\): env 1: expected finite"):
        env.step(td)
    _assert_same_state(before, _env_state(env))


def test_casn_env_worker_action_of_wrong_shape_changes_nothing():
    env, td = _casn_env(robot_action="continuous", workers_as_agents=True)
    td.set(("robot", "action"), torch.ones(4, 1, 2))
    td.set(("worker", "action"), torch.zeros(4, 3, 3))
    before = _env_state(env)
    with pytest.raises(ValueError, match=r"\('worker', 'action'\): expected shape \[4, 3, 2\]"):
        env.step(td)
    _assert_same_state(before, _env_state(env))


def test_casn_env_huge_finite_velocities_are_capped_along_their_direction():
    env, td = _casn_env(robot_action="continuous", workers_as_agents=True)
    td.set(("robot", "action"), torch.tensor([1e38, 1e38]).expand(4, 1, 2).clone())
    td.set(("worker", "action"), torch.tensor([-3e38, 0.0]).expand(4, 3, 2).clone())
    env.step(td)
    w = env.world
    assert torch.allclose(w.robot_velocity, torch.full((4, 2), 2**-0.5))
    assert torch.allclose(w.velocity, torch.tensor([-1.0, 0.0]).expand(4, 3, 2))
    assert all(bool(v.isfinite().all()) for v in (w.position, w.robot_position))


def test_casn_env_validation_can_be_skipped():
    env, td = _casn_env(validate_inputs=False)
    td.set(("robot", "action"), torch.full((4, 1), 3))
    env.step(td)  # the trusted path still steps
    assert env.validate_inputs is False
    env.validate_inputs = True
    td = env.reset()
    td.set(("robot", "action"), torch.full((4, 1), 99))
    with pytest.raises(ValueError, match="env 0"):
        env.step(td)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("_reset", torch.tensor([[0.5], [0.0], [0.0], [0.0]]), r"^_reset: expected a torch.bool"),
        ("_reset", torch.full((4, 1), math.nan), r"^_reset: expected a torch.bool"),
        ("_reset", torch.ones(4, 2, dtype=torch.bool), r"^_reset: .*shape \[4, 1\]"),
        (("robot", "_reset"), torch.ones(4, 1, 1), r"^\('robot', '_reset'\): expected"),
        ("episode_seed", torch.full((4,), math.nan), r"^episode_seed: expected integer"),
    ],
)
def test_casn_env_bad_reset_input_resets_nothing(key, value, message):
    from tensordict import TensorDict

    env, _ = _casn_env()
    td = TensorDict({"_reset": torch.ones(4, 1, dtype=torch.bool)}, batch_size=[4])
    td.set(key, value)
    before = _env_state(env)
    with pytest.raises(ValueError, match=message):
        env.reset(td)
    _assert_same_state(before, _env_state(env))


@pytest.mark.parametrize(
    "seeds, env_ids, message",
    [
        ([7], [-1], r"^env_ids: expected indices in \[0, 4\), got -1"),
        ([7], [4], r"^env_ids: expected indices in \[0, 4\), got 4"),
        ([7, 8], [1, 1], r"^env_ids: each env may be reset once"),
        ([7.5, 1, 2, 3], None, r"^seeds: expected integers"),
        ([2**64, 1, 2, 3], None, r"^seeds: .* does not fit in int64"),
        (torch.full((4,), math.nan), None, r"^seeds: expected integers, got a torch.float32"),
        ([True, False, True, True], None, r"^seeds: expected integers"),
    ],
)
def test_reset_with_seeds_refuses_before_any_change(seeds, env_ids, message):
    env, _ = _casn_env()
    before = _env_state(env)
    with pytest.raises(ValueError, match=message):
        env.reset_with_seeds(seeds, env_ids)
    _assert_same_state(before, _env_state(env))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(seed=2**63), r"^seed: expected an int in \[-2\*\*63, 2\*\*63\)"),
        (dict(seed=-(2**63) - 1), r"^seed: "),
        (dict(seed=1.9), r"^seed: expected an int, got 1.9"),
        (dict(seed=True), r"^seed: expected an int"),
        (dict(num_envs=0), r"^num_envs: expected an int >= 1"),
        (dict(num_envs=2.0), r"^num_envs: expected an int"),
        (dict(dtype=torch.float16), r"^dtype: "),
        (dict(device="meta"), r"^device: "),
        (dict(device="nope"), r"^device: "),
        (dict(workers_as_agents="yes"), r"^workers_as_agents: "),
        (dict(validate_inputs=1), r"^validate_inputs: "),
        (dict(curriculum=5), r"^curriculum: "),
        (dict(humans_see_robot="False"), r"^humans_see_robot: "),
    ],
)
def test_casn_env_constructor_refuses_naming_the_argument(kwargs, message):
    from casn_marl.torchrl import CASNEnv

    args = dict(num_envs=2, n_humans=2, max_humans=2)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        CASNEnv(**args)


def test_casn_env_accepts_numpy_ints_and_the_whole_int64_seed_range():
    from casn_marl.torchrl import CASNEnv

    env = CASNEnv(np.int64(2), n_humans=np.int64(2), max_humans=np.int64(3), seed=np.int64(5))
    assert env.seed_base == 5 and env.num_envs == 2
    crowds = []
    for seed in (0, -1, 2**32 + 1):
        env = CASNEnv(1, n_humans=3, max_humans=3, seed=seed)
        env.reset()
        crowds.append(env.world.position.clone())
    assert not torch.equal(crowds[0], crowds[1]) and not torch.equal(crowds[0], crowds[2])
    env = CASNEnv(2, n_humans=2, max_humans=2, seed=2**63 - 1)
    env.reset()
    env.reset()  # the automatic seeds wrap around within int64
    assert env.world.seed.tolist() == [-(2**63) + 1, -(2**63) + 2]


def test_pettingzoo_pad_agents_must_be_a_bool():
    import casn_marl

    with pytest.raises(ValueError, match="^pad_agents: expected True or False, got 'False'"):
        casn_marl.parallel_env(pad_agents="False")


@pytest.mark.parametrize("seed", [2**63 - 22, 2**63 - 1, -(2**63)])
def test_pettingzoo_accepts_seeds_at_the_ends_of_int64(seed):
    import casn_marl

    env = casn_marl.parallel_env(n_humans=3)
    env.reset(seed=1)
    env.reset(seed=seed)  # the bank's run of following seeds stops at 2**63 - 1
    assert env.episode_seed == seed
    assert bool(env.world.position.isfinite().all())
    if seed == 2**63 - 1:
        with pytest.raises(ValueError, match="^seed: .* does not fit in int64"):
            env.reset()  # the case counter would pass 2**63 - 1
        assert env.episode_seed == seed
