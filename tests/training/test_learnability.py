"""Each learner solves a small crossing within the suite's budget.

The task: one ORCA worker, the goal 1.5 m (3 m for the value learner) ahead, an 8 s
limit, 64 envs. An untrained policy fails it; each trained one must reach >= 0.9 success
on 100 test cases (model-free DQN: on two of three training seeds), in well under a
minute of training on one core.
"""

import pytest
import torch
from tiny_runs import tiny_config
from torchrl.envs.utils import ExplorationType, set_exploration_type

from casn_marl.evaluation import evaluate
from casn_marl.robot_policies import observation_td, resolve_policy
from casn_marl.training import train

pytestmark = pytest.mark.slow


def _task(goal_y: float) -> dict:
    return {"time_limit": 8.0, "timeout_margin": 0.0, "robot_goal": [0.0, goal_y]}


#: algo -> (goal y, batches of 1,024 frames, extra config)
CASES = {
    "casn-ppo": (-2.5, 15, {"optim.lr": 1e-3, "optim.minibatch_size": 256}),
    "casn-trpo": (-2.5, 10, {"loss.max_kl": 0.02}),
    "casn-dqn-q": (
        -2.5,
        10,
        {"optim.batch_size": 256, "optim.updates_per_frame": 0.05, "optim.eps_decay_episodes": 500},
    ),
    # The value learner warm-starts on 64 ORCA demonstrations (CrowdNav's protocol): its
    # memory keeps no timeout, so without them nothing would enter it on a 3 m crossing.
    "casn-dqn": (
        -1.0,
        10,
        {
            "optim.batch_size": 64,
            "optim.lr": 0.01,
            "optim.eps_decay_episodes": 200,
            "imitation.episodes": 64,
            "imitation.epochs": 10,
            "imitation.batch_size": 64,
        },
    ),
}


def _config(algo: str, batches: int):
    goal, _, extra = CASES[algo]
    return tiny_config(
        algo,
        frames=1024 * batches,
        **{
            "env.n_humans": 1,
            "env.max_humans": 1,
            "env.human_policy": "orca",
            "env.world": _task(goal),
            "collector.num_envs": 64,
            "collector.frames_per_batch": 1024,
            "checkpoint_every": 1000,
            **extra,
        },
    )


def _success(policy, goal: float) -> float:
    res = evaluate(policy, n_humans=1, episodes=100, **policy.world_config(), **_task(goal))
    return res.summary["success_rate"]


def _untrained_success(algo: str) -> float:
    """The same networks as the run starts them (its seed), before any update."""
    from casn_marl.algorithms.sarl import sarl_lookahead
    from casn_marl.models import make_actor_critic, make_qvalue_actor, make_value_module
    from casn_marl.robot_policies import RobotPolicy
    from casn_marl.training.envs import make_env

    cfg = _config(algo, 1)
    env = make_env(cfg, num_envs=1)
    torch.manual_seed(cfg.seed)
    if cfg.learner == "value":
        value = make_value_module()
        policy = RobotPolicy("untrained", lambda w: sarl_lookahead(w, value).action)
    else:
        spec = env.full_action_spec_unbatched
        actor = make_qvalue_actor(spec) if cfg.learner == "dqn" else make_actor_critic(spec)[0]

        def act(world):
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                return actor(observation_td(world)).get(("robot", "action"))[:, 0]

        policy = RobotPolicy("untrained", act)
    policy.action_frame = "goal"
    return _success(policy, CASES[algo][0])


#: Training seeds tried, and how many must solve the task. Model-free DQN on this task is
#: bimodal across seeds (1.0 or under 0.1 success after 10 or 15 batches, whatever its
#: replay ratio: measured on seeds 2000, 1 and 7), so it must solve it on two of three.
SEEDS = {"casn-dqn-q": ((2000, 1, 7), 2)}


@pytest.mark.parametrize("algo", list(CASES))
def test_learner_solves_a_small_crossing(algo, tmp_path):
    goal, batches, _ = CASES[algo]
    assert _untrained_success(algo) < 0.5  # the task is not solved by chance
    seeds, needed = SEEDS.get(algo, ((None,), 1))
    results = []
    for seed in seeds:
        cfg = _config(algo, batches)
        if seed is not None:
            cfg.seed = seed
        out = tmp_path / f"{algo}-{seed}"
        train(cfg, out, progress=False)
        results.append(_success(resolve_policy(str(out)), goal))
        solved = sum(r >= 0.9 for r in results)
        if solved >= needed or solved + len(seeds) - len(results) < needed:
            break
    assert solved >= needed, f"success per seed {dict(zip(seeds, results, strict=False))}"
