"""CASN-TRPO learns to go round an obstacle in a tiny corridor.

The task: a 2.2 m wide corridor with a column on the straight line from the robot's start
to its goal, one worker at work by a wall, an 8 s limit, 64 envs. A robot that walks
straight hits the column (a collision with an obstacle). Warm-started on 128 ORCA
demonstrations (CrowdNav's protocol), CASN-TRPO must reach >= 0.9 success on 100 test
cases without hitting the column, and arrive sooner than the ORCA robot it imitated: the
robot's obstacle rows carry what it needs to learn the way round.

Without the warm start, 25 batches of TRPO alone did not find the way round (every
episode hit the column).
"""

import pytest
from tiny_runs import tiny_config

from casn_marl.evaluation import evaluate
from casn_marl.robot_policies import RobotPolicy, resolve_policy
from casn_marl.training import train

pytestmark = pytest.mark.slow

TINY_CORRIDOR = """
name = "tiny_corridor"
bounds = [-1.5, -2.5, 1.5, 2.5]

[[obstacle]]
kind = "wall"
vertices = [[-1.3, -2.3], [-1.1, -2.3], [-1.1, 2.3], [-1.3, 2.3]]

[[obstacle]]
kind = "wall"
vertices = [[1.1, -2.3], [1.3, -2.3], [1.3, 2.3], [1.1, 2.3]]

[[obstacle]]
kind = "column"
vertices = [[0.05, -0.25], [0.55, -0.25], [0.55, 0.25], [0.05, 0.25]]

[robot]
start = { rect = [-0.05, -1.55, 0.05, -1.45] }
goal = { rect = [-0.05, 1.45, 0.05, 1.55] }

[[workers.in_activity]]
work_spots = [[-0.7, 2.0], [0.7, -2.0]]
behaviour = "stand"
"""

WORLD = {"time_limit": 8.0, "timeout_margin": 0.0}


def _success(policy, layout) -> dict:
    res = evaluate(
        policy, n_humans=1, episodes=100, **{**policy.world_config(), **WORLD}, layout=layout
    )
    return res.summary


def test_casn_trpo_learns_to_go_round_a_column(tmp_path):
    layout = tmp_path / "tiny_corridor.toml"
    layout.write_text(TINY_CORRIDOR)
    straight = RobotPolicy("straight", lambda w: _towards_goal(w), robot_action="continuous")
    walked = _success(straight, str(layout))
    assert walked["collision_rate_obstacle"] > 0.9  # the straight line is blocked
    orca = _success(resolve_policy("orca"), str(layout))
    assert orca["success_rate"] >= 0.9  # the demonstrations go round it

    cfg = tiny_config(
        "casn-trpo",
        frames=1024 * 20,
        **{
            "env.n_humans": 1,
            "env.max_humans": 1,
            "env.human_policy": "orca",
            "env.world": {**WORLD, "layout": str(layout)},
            "collector.num_envs": 64,
            "collector.frames_per_batch": 1024,
            "checkpoint_every": 1000,
            "loss.max_kl": 0.02,
            # CrowdNav's warm start: ORCA demonstrations in the same corridor
            "imitation.episodes": 128,
            "imitation.epochs": 10,
            "imitation.batch_size": 64,
        },
    )
    train(cfg, tmp_path / "run", progress=False)
    trained = _success(resolve_policy(str(tmp_path / "run")), str(layout))
    assert trained["success_rate"] >= 0.9, trained
    assert trained["collision_rate_obstacle"] <= 0.05, trained
    # TRPO improved on its demonstrations, which slow down before the column
    assert trained["avg_duration_s"] < orca["avg_duration_s"], (trained, orca)


def _towards_goal(world):
    to_goal = world.robot_goal - world.robot_position
    return to_goal / to_goal.norm(dim=-1, keepdim=True).clamp_min(1.0)
