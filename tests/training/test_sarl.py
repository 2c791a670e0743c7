"""SARL's batched one-step lookahead against a naive per-action reference."""

from __future__ import annotations

import copy
import importlib.util
import warnings

import pytest
import torch

from casn_marl import CrowdWorld
from casn_marl.algorithms.sarl import (
    CompiledValue,
    evaluate_value,
    sarl_lookahead,
    sarl_value_target,
)
from casn_marl.models import SARLValueNet, make_value_module

B = 5
POLICIES = [
    "linear",
    pytest.param(
        "orca",
        marks=pytest.mark.skipif(
            importlib.util.find_spec("casn_marl.orca") is None, reason="casn_marl.orca missing"
        ),
    ),
]


def fixed_world(
    policy: str, kinematics: str = "holonomic", action_frame: str = "world"
) -> CrowdWorld:
    """Five envs a few steps in, then edited so every outcome occurs among the 81 actions:
    0 plain, 1 next to the goal (successes), 2 a worker at arm's length (collisions and
    discomfort), 3 at the time limit (timeouts), 4 no active worker."""
    world = CrowdWorld(
        batch_size=B,
        human_policy=policy,
        n_humans=[3, 5],
        max_humans=5,
        kinematics=kinematics,
        action_frame=action_frame,
    )
    world.reset(torch.arange(B) + 10)
    g = torch.Generator().manual_seed(0)
    for _ in range(4):  # random headings, the two slowest speeds
        world.step(
            1 + 5 * torch.randint(16, (B,), generator=g) + torch.randint(2, (B,), generator=g)
        )
    assert not world.done.any()
    world.robot_position[1] = world.robot_goal[1] - torch.tensor([0.0, 0.35])
    world.position[2, 0] = world.robot_position[2] + torch.tensor([0.7, 0.0])
    world.velocity[2, 0] = 0.0
    world.active[2, 0] = True
    world.time[3] = world.config.time_limit - world.config.timeout_margin
    world.active[4] = False
    return world


def reference(world: CrowdWorld, net, gamma: float):
    """Per action: copy the world, step it, evaluate the observation it produces."""
    reward, terminal, scores = (
        torch.zeros(B, 81),
        torch.zeros(B, 81, dtype=torch.bool),
        torch.zeros(B, 81),
    )
    discount = gamma ** (world.config.time_step * world.robot_v_pref)
    for a in range(81):
        twin = copy.deepcopy(world)
        out = twin.step(torch.full((B,), a))
        with torch.no_grad():
            value = evaluate_value(net, twin.robot_observation())
        reward[:, a], terminal[:, a] = out.reward, out.done
        scores[:, a] = out.reward + discount * value
    return reward, terminal, scores


@pytest.mark.parametrize(
    "kinematics, action_frame",
    [("holonomic", "world"), ("holonomic", "goal"), ("unicycle", "world")],
)
@pytest.mark.parametrize("policy", POLICIES)
def test_lookahead_matches_per_action_reference(policy, kinematics, action_frame):
    torch.manual_seed(0)
    world = fixed_world(policy, kinematics, action_frame)
    net = SARLValueNet()
    before = {k: v.clone() for k, v in vars(world).items() if isinstance(v, torch.Tensor)}
    result = sarl_lookahead(world, net, gamma=0.9)
    for k, v in before.items():  # the lookahead leaves the world alone
        assert torch.equal(getattr(world, k), v), k

    reward, terminal, scores = reference(world, net, 0.9)
    assert result.scores.shape == result.reward.shape == result.terminal.shape == (B, 81)
    assert result.action.shape == result.greedy_action.shape == (B,)
    assert result.worker_velocity.shape == world.velocity.shape
    # The lookahead runs the world's own transition: its rewards are the step's bits.
    assert torch.equal(result.reward, reward)
    torch.testing.assert_close(result.scores, scores, rtol=0, atol=1e-5)
    assert torch.equal(result.terminal, terminal)
    assert torch.equal(result.action, scores.argmax(-1))
    # Every branch of the reward was exercised.
    cfg = world.config
    assert (reward[1] == cfg.success_reward).any()
    assert (reward[2] == cfg.collision_penalty).any()
    assert ((reward[2] < 0) & (reward[2] > cfg.collision_penalty)).any()  # discomfort
    assert terminal[3].all() and (reward[3] == 0).all()
    assert not terminal[4].any() and (reward[4] == 0).all()


def test_one_network_call_per_decision_and_tensordict_module():
    world = fixed_world("linear")
    net = SARLValueNet()
    calls = []
    net.register_forward_hook(lambda module, args, out: calls.append(args[0].shape))
    result = sarl_lookahead(world, net)
    assert calls == [torch.Size([B * 81, 6])]
    # The same network as a TorchRL ValueOperator gives the same scores, in one call too.
    calls.clear()
    td_result = sarl_lookahead(world, make_value_module(net))
    assert len(calls) == 1
    torch.testing.assert_close(td_result.scores, result.scores)


@pytest.mark.parametrize("wrap", [False, True], ids=["net", "tensordict-module"])
def test_evaluate_value_in_chunks_gives_the_values_of_one_call(wrap):
    """The lookahead's B x 81 candidates go through the network in chunks of
    ``chunk_frames`` (to stay in cache); the chunks change the calls, not the values."""
    world = fixed_world("linear")
    net = SARLValueNet()
    calls = []
    net.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[0]))
    candidates = world.robot_observation()
    candidates = {k: v[:, None].expand(-1, 3, *v.shape[1:]) for k, v in candidates.items()}
    module = make_value_module(net) if wrap else net
    whole = evaluate_value(module, candidates)  # [B, 3]
    assert whole.shape == (B, 3) and calls == [B * 3]
    calls.clear()
    chunked = evaluate_value(module, candidates, chunk_frames=7)
    assert calls == [7] * (B * 3 // 7) + [B * 3 % 7] * (B * 3 % 7 > 0)
    torch.testing.assert_close(chunked, whole, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="chunk_frames must be >= 1, got 0"):
        evaluate_value(module, candidates, chunk_frames=0)


def test_stepping_with_the_lookahead_commands_matches_its_reward():
    world = fixed_world("linear")
    result = sarl_lookahead(world, SARLValueNet())
    out = world.step(result.action, worker_velocity=result.worker_velocity)
    assert torch.equal(out.reward, result.reward[torch.arange(B), result.action])


def test_epsilon_greedy():
    world = fixed_world("linear")
    net = SARLValueNet()
    greedy = sarl_lookahead(world, net, epsilon=0.0)
    assert torch.equal(greedy.action, greedy.greedy_action)
    g = torch.Generator().manual_seed(3)
    explored = torch.stack(
        [sarl_lookahead(world, net, epsilon=1.0, generator=g).action for _ in range(4)]
    )
    assert not (explored == greedy.greedy_action).all()
    again = sarl_lookahead(world, net, epsilon=1.0, generator=torch.Generator().manual_seed(3))
    assert torch.equal(again.action, explored[0])  # reproducible from the generator
    assert ((explored >= 0) & (explored < 81)).all()


def test_unscored_explorers_keep_every_action():
    """score_explored=False skips the value network on the envs that explore, and
    changes neither the RNG draws nor any action; the scored envs keep their scores."""
    world = fixed_world("linear")
    net = SARLValueNet()
    full = sarl_lookahead(world, net, epsilon=0.5, generator=torch.Generator().manual_seed(1))
    lean = sarl_lookahead(
        world, net, epsilon=0.5, generator=torch.Generator().manual_seed(1), score_explored=False
    )
    explored = lean.scores.isnan().all(-1)
    assert 0 < int(explored.sum()) < B  # both kinds occur with this seed
    assert torch.equal(lean.action, full.action)
    assert torch.equal(lean.greedy_action[explored], torch.full_like(lean.action[explored], -1))
    assert torch.equal(lean.greedy_action[~explored], full.greedy_action[~explored])
    torch.testing.assert_close(lean.scores[~explored], full.scores[~explored])
    assert not lean.scores[~explored].isnan().any()
    assert torch.equal(lean.reward, full.reward) and torch.equal(lean.terminal, full.terminal)


@pytest.mark.slow
def test_compiled_value_scores_as_the_eager_network():
    """CompiledValue: the same lookahead, to float rounding, on envs whose active slots
    differ (env 4 has none); it follows parameter updates and survives pickling."""
    import pickle

    world = fixed_world("linear")
    net = SARLValueNet()
    compiled = CompiledValue(make_value_module(net))
    eager = sarl_lookahead(world, net)
    fast = sarl_lookahead(world, compiled)
    assert compiled.failed is None
    torch.testing.assert_close(fast.scores, eager.scores, rtol=1e-5, atol=1e-6)
    assert torch.equal(fast.action, eager.action)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(1.5)
    updated = sarl_lookahead(world, net).scores
    assert not torch.allclose(updated, eager.scores)
    close = {"rtol": 1e-5, "atol": 1e-6}
    torch.testing.assert_close(sarl_lookahead(world, compiled).scores, updated, **close)
    again = pickle.loads(pickle.dumps(compiled))
    torch.testing.assert_close(sarl_lookahead(world, again).scores, updated, **close)


def test_compiled_value_falls_back_to_eager(monkeypatch):
    def broken(module, **kwargs):
        def call(*args):
            raise RuntimeError("no C++ compiler\nmore lines")

        return call

    monkeypatch.setattr(torch, "compile", broken)
    world = fixed_world("linear")
    net = SARLValueNet()
    compiled = CompiledValue(net)
    match = r"torch.compile failed \(RuntimeError: no C\+\+ compiler\); scoring eagerly"
    with pytest.warns(RuntimeWarning, match=match):
        fast = sarl_lookahead(world, compiled)
    assert isinstance(compiled.failed, RuntimeError)
    assert torch.equal(fast.scores, sarl_lookahead(world, net).scores)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once: later calls go eager without a word
        assert torch.equal(sarl_lookahead(world, compiled).scores, fast.scores)


def test_value_target():
    world = fixed_world("linear")
    net = SARLValueNet()
    obs = world.robot_observation()
    reward = torch.linspace(-0.25, 1.0, B)
    terminal = torch.tensor([True, False, False, True, False])
    target = sarl_value_target(
        reward, obs, terminal, net, gamma=0.9, time_step=0.25, v_pref=world.robot_v_pref
    )
    with torch.no_grad():
        value = net(obs["robot_state"], obs["workers"], obs["worker_mask"]).squeeze(-1)
    expected = torch.where(terminal, reward, reward + 0.9**0.25 * value)
    torch.testing.assert_close(target, expected)
    assert target.shape == (B,)


def test_the_step_after_a_lookahead_reuses_its_orca_call(monkeypatch):
    import casn_marl.orca

    calls = []
    orca = casn_marl.orca.orca_velocities
    monkeypatch.setattr(
        casn_marl.orca, "orca_velocities", lambda *a, **k: calls.append(1) or orca(*a, **k)
    )
    world, twin = fixed_world("orca"), fixed_world("orca")
    net = SARLValueNet()
    for _ in range(3):
        calls.clear()
        action = sarl_lookahead(world, net).action
        out = world.step(action)
        assert len(calls) == 1  # the step took the lookahead's commands
        ref = twin.step(action)  # no lookahead: the step calls ORCA itself
        assert torch.equal(out.reward, ref.reward)
        assert torch.equal(world.position, twin.position)
        assert torch.equal(world.velocity, twin.velocity)
    # An edit in place between the lookahead and the step is seen: ORCA runs again.
    calls.clear()
    sarl_lookahead(world, net)
    world.position[0, 0] += 0.5
    twin.position[0, 0] += 0.5
    world.step(action)
    assert len(calls) == 2  # the lookahead's and the step's own
    twin.step(action)
    assert torch.equal(world.velocity, twin.velocity)


class ConstantValue(torch.nn.Module):
    """V = 5 for every state, the states after a collision or at the goal included."""

    def forward(self, robot_state, workers, worker_mask):
        return torch.full((*robot_state.shape[:-1], 1), 5.0)


def test_terminal_scores_reward_scores_collisions_and_goals_by_their_reward():
    world = fixed_world("linear")
    boot = sarl_lookahead(world, ConstantValue())
    ours = sarl_lookahead(world, ConstantValue(), terminal_scores="reward")
    discount = 0.9 ** (world.config.time_step * world.robot_v_pref)  # [B]
    torch.testing.assert_close(boot.scores, boot.reward + 5.0 * discount[:, None])
    collision = boot.terminal & (boot.reward == world.config.collision_penalty)
    success = boot.terminal & (boot.reward == world.config.success_reward)
    assert collision[2].any() and success[1].any() and boot.terminal[3].all()
    ending = collision | success
    assert torch.equal(ours.scores[ending], ours.reward[ending])
    assert torch.equal(ours.scores[~ending], boot.scores[~ending])  # timeouts bootstrap
    assert torch.equal(ours.reward, boot.reward) and torch.equal(ours.terminal, boot.terminal)
    # Every env has a safe action, so none chooses a collision (env 2: a worker at arm's length).
    assert (~collision).any(dim=1).all()
    assert not collision[torch.arange(B), ours.greedy_action].any()
    with pytest.raises(ValueError, match="terminal_scores must be one of"):
        sarl_lookahead(world, ConstantValue(), terminal_scores="zero")
