"""Bad input raises a clear error before any state changes (issue 13, items 1-7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from casn_marl.config import CrowdConfig
from casn_marl.core import CrowdWorld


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
