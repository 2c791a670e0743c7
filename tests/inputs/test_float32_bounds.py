"""Finite values that overflow float32 (issue 38, defect 1): every coordinate and size has a
documented physical range (``casn_marl.config.LIMITS``); a value outside it is refused,
naming the field and the bound, so nothing the world accepts turns into inf or NaN."""

from __future__ import annotations

import math

import pytest
import torch

from casn_marl.config import LIMITS, CrowdConfig
from casn_marl.world import CrowdWorld

ROBOT = {"position": [0.0, -4.0], "goal": [0.0, 4.0]}


def _crowd(x):
    return {"robot": ROBOT, "workers": [{"position": [x, 0.0], "goal": [0.0, 1.0]}]}


@pytest.mark.parametrize(
    "field, value",
    [
        ("circle_radius", 1e30),
        ("square_width", 1e39),
        ("robot_goal", (1e39, 0.0)),
        ("robot_start", (0.0, -2e19)),
        ("zones", (1e39, 0.3, 0.4)),
        ("discomfort_factor", 1e39),
        ("robot_radius", 1e39),
        ("human_v_pref", 1e20),
        ("neighbor_dist", 1e39),
        ("time_horizon", 1e39),
        ("success_reward", 1e39),
        ("time_limit", 1e308),
        ("time_step", 1e-300),
        ("max_neighbors", 10**20),
        ("max_humans", 10**5),
    ],
)
def test_values_past_their_physical_range_are_refused(field, value):
    with pytest.raises(ValueError, match=rf"^{field}: "):
        CrowdConfig(**{field: value})


def test_episode_length_is_bounded():
    with pytest.raises(ValueError, match=r"time_step: .* above the limit of 1000000"):
        CrowdConfig(time_limit=LIMITS["time"], time_step=LIMITS["time_step"][0])


def test_largest_accepted_values_stay_finite_in_float32():
    top = LIMITS["coordinate"]
    cfg = CrowdConfig(
        circle_radius=LIMITS["size"],
        robot_start=(-top, -top),
        robot_goal=(top, top),
        zones=LIMITS["radius"],
        discomfort_factor=LIMITS["reward"],
        human_v_pref=LIMITS["speed"],
        success_reward=-LIMITS["reward"],
        n_humans=3,
    )
    world = CrowdWorld(cfg, batch_size=2)
    world.reset([0, 1])
    for _ in range(3):
        result = world.step(torch.zeros(2, dtype=torch.int64))
        assert torch.isfinite(result.reward).all()
    for obs in (world.robot_observation(), world.worker_observation()):
        for value in obs.values():
            if value.is_floating_point():
                assert torch.isfinite(value).all()


@pytest.mark.parametrize(
    "x", [2e19, -1e39, pytest.param(10**400, id="400-digits"), math.inf, 1000.5]
)
def test_a_worker_past_the_coordinate_range_is_refused_in_every_view(x):
    import casn_marl
    from casn_marl.torchrl import CASNEnv

    world = CrowdWorld(n_humans=1, batch_size=1)
    world.reset([0])
    before = world.position.clone()
    with pytest.raises(ValueError, match=r"crowds\[0\]\.workers\[0\]\.position: .*1000 m"):
        world.reset_with_crowds([_crowd(x)], [0])
    assert torch.equal(world.position, before)
    env = CASNEnv(1, n_humans=1, seed=0)
    with pytest.raises(ValueError, match=r"crowds\[0\]\.workers\[0\]\.position"):
        env.reset_with_crowds([_crowd(x)])
    pz = casn_marl.parallel_env(n_humans=1)
    with pytest.raises(ValueError, match=r"crowds\[0\]\.workers\[0\]\.position"):
        pz.reset(seed=0, options={"crowd": _crowd(x)})


def test_pretrained_policy_plays_finite_logits_at_the_edge_of_the_range():
    from casn_marl.evaluation import evaluate_policy

    edge = LIMITS["coordinate"]
    crowds = [_crowd(edge), _crowd(-edge)]
    _, summary, _ = evaluate_policy("pretrained:casn-trpo", 1, 2, crowds=crowds)
    assert all(math.isfinite(v) for v in summary.values() if isinstance(v, float)), summary
