"""TRPO on TorchRL modules: the trust region holds, and CartPole improves."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torch.nn.utils import parameters_to_vector
from torchrl.collectors import Collector
from torchrl.data import Categorical, Composite
from torchrl.envs import GymEnv, RewardSum, TransformedEnv
from torchrl.modules import ProbabilisticActor, ValueOperator

from casn_marl.algorithms.trpo import TRPO, conjugate_gradient
from casn_marl.models import OBSERVATION_KEYS, make_categorical_actor, make_value_module

MAX_KL = 0.01
KL_TOL = 1e-6


def test_conjugate_gradient_solves_spd_system():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(6, 6, generator=g, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(6, dtype=torch.float64)
    b = torch.randn(6, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iters=20)
    torch.testing.assert_close(a @ x, b)


def cartpole_agents():
    actor = ProbabilisticActor(
        TensorDictModule(
            nn.Sequential(nn.Linear(4, 32), nn.Tanh(), nn.Linear(32, 2)),
            in_keys=["observation"],
            out_keys=["logits"],
        ),
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
    )
    value = ValueOperator(
        nn.Sequential(nn.Linear(4, 32), nn.Tanh(), nn.Linear(32, 1)), in_keys=["observation"]
    )
    return actor, value


@pytest.mark.slow
def test_trpo_cartpole_respects_trust_region_and_improves():
    torch.manual_seed(0)
    env = TransformedEnv(GymEnv("CartPole-v1", categorical_action_encoding=True), RewardSum())
    env.set_seed(0)
    actor, value = cartpole_agents()
    trpo = TRPO(
        actor,
        value,
        max_kl=MAX_KL,
        damping=0.1,
        cg_iters=10,
        backtrack_iters=10,
        backtrack_coeff=0.5,
        value_lr=3e-3,
        value_epochs=5,
        value_minibatch_size=256,
        gamma=0.99,
        lmbda=0.95,
    )
    collector = Collector(
        env, actor, frames_per_batch=1000, total_frames=8000, auto_register_policy_transforms=False
    )
    start = parameters_to_vector(actor.parameters()).detach().clone()
    returns, logs = [], []
    for batch in collector:
        done = batch["next", "done"].squeeze(-1)
        returns.append(batch["next", "episode_reward"][done].mean().item())
        logs.append(trpo.update(batch))
        collector.update_policy_weights_()
    collector.shutdown()

    for log in logs:
        assert all(torch.isfinite(v) for v in log.values())
        assert log["kl"] <= MAX_KL + KL_TOL
        if log["accepted"]:
            assert log["surrogate_after"] > log["surrogate_before"]
            assert 0 < log["step_fraction"] <= 1
    assert sum(bool(log["accepted"]) for log in logs) >= len(logs) - 1
    assert not torch.equal(parameters_to_vector(actor.parameters()), start)
    # Seeded, so deterministic: ~22 steps per episode at first, well above 60 by the end.
    assert sum(returns[-2:]) / 2 > 2 * sum(returns[:2]) / 2, returns


def test_rejected_step_restores_the_policy():
    torch.manual_seed(0)
    actor, value = cartpole_agents()
    trpo = TRPO(actor, value, max_kl=MAX_KL, value_epochs=1, value_minibatch_size=100_000)
    t = 16
    batch = TensorDict(
        {
            "observation": torch.randn(t, 4),
            "action": torch.randint(2, (t,)),
            "next": {
                "observation": torch.randn(t, 4),
                "reward": torch.zeros(t, 1),
                "done": torch.zeros(t, 1, dtype=torch.bool),
                "terminated": torch.zeros(t, 1, dtype=torch.bool),
            },
        },
        batch_size=[t],
    )
    # Zero rewards and a zero value net: every advantage is 0, so is the gradient.
    for p in value.parameters():
        p.data.zero_()
    trpo.value_optimizer.param_groups[0]["lr"] = 0.0
    start = parameters_to_vector(actor.parameters()).detach().clone()
    log = trpo.update(batch)
    assert not log["accepted"] and log["step_fraction"] == 0 and log["kl"] == 0
    assert torch.equal(parameters_to_vector(actor.parameters()), start)


@pytest.mark.parametrize("group_done", [False, True])
def test_trpo_on_robot_group_layout(group_done):
    """CASNEnv's layout: [B, T] batch, robot group with an agent dim of 1, SARL networks."""
    torch.manual_seed(1)
    b, t, n = 3, 6, 4
    spec = Composite(robot=Composite(action=Categorical(81, shape=(1,)), shape=(1,)))
    actor = make_categorical_actor(spec)
    value = make_value_module()

    def obs():
        values = (
            torch.randn(b, t, 1, 6),
            torch.randn(b, t, 1, n, 11),
            torch.rand(b, t, 1, n) < 0.7,
        )
        return dict(zip(OBSERVATION_KEYS, values))

    done = torch.rand(b, t, 1) < 0.2
    batch = TensorDict(obs(), batch_size=[b, t])
    batch["next"] = TensorDict(obs(), batch_size=[b, t])
    batch["next", "robot", "reward"] = torch.randn(b, t, 1, 1)
    batch["next", "done"] = done
    batch["next", "terminated"] = done.clone()
    if group_done:
        batch["next", "robot", "done"] = done[..., None]
        batch["next", "robot", "terminated"] = done[..., None].clone()
    with torch.no_grad():
        actor(batch)
    trpo = TRPO(actor, value, max_kl=MAX_KL, gamma=0.9, lmbda=0.95)
    assert trpo.reward_key == ("robot", "reward") and trpo.done_key == ("robot", "done")
    start = parameters_to_vector(actor.parameters()).detach().clone()
    log = trpo.update(batch)
    assert all(torch.isfinite(v) for v in log.values())
    assert log["kl"] <= MAX_KL + KL_TOL
    assert log["accepted"] and log["surrogate_after"] > log["surrogate_before"]
    assert not torch.equal(parameters_to_vector(actor.parameters()), start)
    assert batch["robot", "advantage"].shape == (b, t, 1, 1)
    assert batch["next", "robot", "done"].shape == (b, t, 1, 1)


def test_mean_kl_stays_finite_for_peaked_categoricals():
    """torch's Categorical KL is inf once a ~1e-45 mass underflows; TRPO's must not be."""
    from torch.distributions import Categorical, OneHotCategorical, kl_divergence

    from casn_marl.algorithms.trpo import mean_kl

    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(6, 81, generator=g), torch.randn(6, 81, generator=g)
    for cls in (Categorical, OneHotCategorical):
        expected = kl_divergence(cls(logits=a), cls(logits=b)).mean()
        torch.testing.assert_close(mean_kl(cls(logits=a), cls(logits=b)), expected)
    # A cloned policy: one action at ~1, the rest at logits near -103 (mass ~1e-45).
    peaked = torch.full((1, 81), -103.5)
    peaked[0, 0] = 0.0
    moved = peaked.clone()
    moved[0, 1:] = -110.0  # those masses underflow to exactly 0
    old, new = Categorical(logits=peaked), Categorical(logits=moved)
    assert torch.isinf(kl_divergence(old, new)).all()
    kl = mean_kl(old, new)
    assert torch.isfinite(kl) and 0 <= kl < 1e-40


def test_bootstrap_values_match_torchrl_two_passes():
    """One value pass (shifted, plus the true next observations where an episode was
    truncated or the batch ends) gives GAE exactly what TorchRL's two passes give."""
    from torchrl.objectives.value import GAE

    from casn_marl.algorithms.values import bootstrap_values
    from casn_marl.models import make_actor_critic
    from casn_marl.torchrl import CASNEnv

    torch.manual_seed(0)
    # A 3 s time limit: timeouts (truncations) and collisions (terminations) in 40 steps.
    env = CASNEnv(16, n_humans=5, max_humans=5, seed=3, time_limit=3.0)
    actor, critic = make_actor_critic(env.full_action_spec_unbatched)
    batch = Collector(
        env,
        actor,
        frames_per_batch=16 * 40,
        total_frames=-1,
        auto_register_policy_transforms=False,
    ).next()
    from casn_marl.training.ppo import ROBOT_KEYS

    keys = {k: v for k, v in ROBOT_KEYS.items() if k not in ("action", "sample_log_prob")}
    truncated = batch["next", "robot", "done"] & ~batch["next", "robot", "terminated"]
    assert truncated.any() and batch["next", "robot", "terminated"].any()

    reference = batch.clone()
    two_passes = GAE(gamma=0.9, lmbda=0.95, value_network=critic)
    two_passes.set_keys(**keys)
    with torch.no_grad():
        two_passes(reference)

    one_pass = GAE(gamma=0.9, lmbda=0.95, value_network=None)
    one_pass.set_keys(**keys)
    bootstrap_values(critic, batch, done_key=keys["done"], terminated_key=keys["terminated"])
    one_pass(batch)
    for key in [("robot", "advantage"), ("robot", "value_target"), ("robot", "state_value")]:
        torch.testing.assert_close(batch[key], reference[key], atol=1e-5, rtol=1e-5)
    live = ~batch["next", "robot", "terminated"]
    torch.testing.assert_close(
        batch["next", "robot", "state_value"][live],
        reference["next", "robot", "state_value"][live],
        atol=1e-5,
        rtol=1e-5,
    )


def test_trpo_old_policy_from_collected_logits_matches_forward():
    """The "old" distribution is rebuilt from the logits in the batch; it equals the
    actor's forward on the same observations, so the update is unchanged by skipping it."""
    from casn_marl.models import make_actor_critic
    from casn_marl.torchrl import CASNEnv

    torch.manual_seed(0)
    env = CASNEnv(8, n_humans=5, max_humans=5, seed=4)
    actor, critic = make_actor_critic(env.full_action_spec_unbatched)
    batch = (
        Collector(
            env,
            actor,
            frames_per_batch=8 * 6,
            total_frames=-1,
            auto_register_policy_transforms=False,
        )
        .next()
        .reshape(-1)
    )
    trpo = TRPO(actor, critic)
    collected = trpo._collected_dist(batch)
    with torch.no_grad():
        forward = actor.get_dist(batch.exclude(("robot", "logits")))
    torch.testing.assert_close(collected.logits, forward.logits, atol=1e-5, rtol=1e-5)
    missing = trpo._collected_dist(batch.exclude(("robot", "logits")))
    torch.testing.assert_close(missing.logits, forward.logits)
