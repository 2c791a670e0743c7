"""SARL networks and their TorchRL wrappers: sizes, shapes, masking, specs."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, OneHot

from casn_marl.models import (
    OBSERVATION_KEYS,
    SARLEncoder,
    SARLPolicyNet,
    SARLQNet,
    SARLValueNet,
    group_action_spec,
    make_categorical_actor,
    make_qvalue_actor,
    make_qvalue_module,
    make_value_module,
)


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def linear(i: int, o: int) -> int:
    return i * o + o


def sarl_params(k: int, out: int) -> int:
    """CrowdNav's SARL sizes: mlp1 (6+k)-150-100, mlp2 100-100-50, attention 200-100-100-1,
    mlp3 56-150-100-100-out."""
    mlp1 = linear(6 + k, 150) + linear(150, 100)
    mlp2 = linear(100, 100) + linear(100, 50)
    attention = linear(200, 100) + linear(100, 100) + linear(100, 1)
    mlp3 = linear(56, 150) + linear(150, 100) + linear(100, 100) + linear(100, out)
    return mlp1 + mlp2 + attention + mlp3


def crowd(*lead: int, n: int = 5, k: int = 11, active: float = 0.6, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(*lead, 6, generator=g),
        torch.randn(*lead, n, k, generator=g),
        torch.rand(*lead, n, generator=g) < active,
    )


def robot_td(batch: int, agent: tuple[int, ...], n: int = 5, seed: int = 0) -> TensorDict:
    """A TensorDict laid out as CASNEnv's robot group, with or without an agent dim."""
    robot_state, workers, mask = crowd(batch, *agent, n=n, seed=seed)
    obs = dict(zip(OBSERVATION_KEYS, (robot_state, workers, mask)))
    return TensorDict(obs, batch_size=[batch])


# -- the networks ------------------------------------------------------------------------------
def test_parameter_counts_match_crowdnav():
    # CrowdNav's SARL value network on its 13-dim joint state has 96,502 parameters.
    assert n_params(SARLValueNet(worker_dim=7)) == sarl_params(7, 1) == 96_502
    assert n_params(SARLValueNet()) == sarl_params(11, 1) == 97_102
    assert n_params(SARLQNet()) == sarl_params(11, 81)
    assert n_params(SARLPolicyNet(worker_dim=7)) == sarl_params(7, 81)


def test_layer_sizes():
    net = SARLValueNet()
    linears = lambda seq: [
        (m.in_features, m.out_features) for m in seq if isinstance(m, torch.nn.Linear)
    ]
    assert linears(net.encoder.mlp1) == [(17, 150), (150, 100)]
    assert isinstance(net.encoder.mlp1[-1], torch.nn.ReLU)  # ReLU on mlp1's last layer too
    assert linears(net.encoder.mlp2) == [(100, 100), (100, 50)]
    assert not isinstance(net.encoder.mlp2[-1], torch.nn.ReLU)
    assert linears(net.encoder.attention) == [(200, 100), (100, 100), (100, 1)]
    assert linears(net.mlp3) == [(56, 150), (150, 100), (100, 100), (100, 1)]


@pytest.mark.parametrize("lead", [(), (3,), (2, 3), (4, 1)])
def test_arbitrary_leading_dims(lead):
    args = crowd(*lead)
    assert SARLValueNet()(*args).shape == (*lead, 1)
    assert SARLQNet()(*args).shape == (*lead, 81)
    assert SARLPolicyNet()(*args).shape == (*lead, 81)
    # Batched equals one at a time.
    net = SARLValueNet()
    flat = [a.reshape(-1, *a.shape[len(lead) :]) for a in args]
    rows = torch.stack([net(*(a[i] for a in flat)) for i in range(flat[0].shape[0])])
    torch.testing.assert_close(net(*args).reshape(-1, 1), rows, rtol=1e-5, atol=1e-6)


def test_same_weights_any_crowd_size_and_padding_is_invisible():
    torch.manual_seed(0)
    net = SARLValueNet()
    robot_state, workers, _ = crowd(4, n=10)
    mask = torch.zeros(4, 10, dtype=torch.bool)
    mask[:, :3] = True
    padded = net(robot_state, workers, mask)
    # Inactive rows hold garbage: it must not matter.
    garbage = torch.where(mask[..., None], workers, torch.randn_like(workers) * 100)
    torch.testing.assert_close(net(robot_state, garbage, mask), padded)
    # The same 3 workers in 3 slots, and permuted.
    torch.testing.assert_close(
        net(robot_state, workers[:, :3], mask[:, :3]), padded, rtol=1e-5, atol=1e-6
    )
    perm = torch.tensor([2, 0, 1])
    torch.testing.assert_close(
        net(robot_state, workers[:, perm], mask[:, perm]), padded, rtol=1e-5, atol=1e-6
    )


def test_trailing_empty_slots_are_skipped_without_changing_values_or_gradients():
    # The encoder drops the slots past the last worker active anywhere in the batch. Row 0
    # fills all 20 slots, so nothing is dropped there: that batch is the reference for
    # rows 1-64, which alone have 5 workers and run on 5 slots.
    torch.manual_seed(0)
    net = SARLPolicyNet()
    robot_state, workers, _ = crowd(65, n=20)
    mask = torch.zeros(65, 20, dtype=torch.bool)
    mask[:, :5] = True
    mask[0] = True
    workers = torch.where(mask[..., None], workers, 0.0)
    c = torch.linspace(-1, 1, 81)

    def rows_1_on(robot_state, workers, mask):
        net.zero_grad()
        out = net(robot_state, workers, mask)[-64:]
        (out * c).sum().backward()
        return out.detach(), [p.grad.clone() for p in net.parameters()]

    slots = []  # how many slots reach mlp1's second layer
    net.encoder.mlp1[2].register_forward_hook(lambda m, args, out: slots.append(out.shape[-2]))
    reference, reference_grads = rows_1_on(robot_state, workers, mask)
    trimmed, trimmed_grads = rows_1_on(robot_state[1:], workers[1:], mask[1:])
    assert slots == [20, 5]
    torch.testing.assert_close(trimmed, reference, rtol=1e-5, atol=1e-6)
    for got, want in zip(trimmed_grads, reference_grads):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-5)
    # The attention weights keep every slot, zero past the last active one.
    _, weights = net.encoder(robot_state[1:], workers[1:], mask[1:], return_weights=True)
    assert weights.shape == (64, 20)
    assert torch.all(weights[:, 5:] == 0)
    torch.testing.assert_close(weights.sum(-1), torch.ones(64))


def test_runs_under_vmap_keeping_every_slot():
    # TorchRL's two-pass GAE vmaps the value network; the slot count cannot be read there.
    net = SARLValueNet()
    args = crowd(3, 4, n=6)
    torch.testing.assert_close(torch.vmap(net)(*args), net(*args), rtol=1e-5, atol=1e-6)


def test_attention_respects_mask():
    enc = SARLEncoder()
    robot_state, workers, mask = crowd(6, n=7)
    mask[0] = False  # no active worker
    mask[1] = True
    out, weights = enc(robot_state, workers, mask, return_weights=True)
    assert out.shape == (6, 56)
    assert torch.all(weights[~mask] == 0)
    torch.testing.assert_close(weights[1:].sum(-1), torch.ones(5))
    assert torch.all(weights[0] == 0)
    torch.testing.assert_close(out[0], torch.cat([robot_state[0], torch.zeros(50)]))


@pytest.mark.parametrize("n", [0, 4])
def test_empty_crowd_is_finite_forward_and_backward(n):
    net = SARLValueNet()
    robot_state, workers, _ = crowd(3, n=n)
    mask = torch.zeros(3, n, dtype=torch.bool)
    value = net(robot_state, workers, mask)
    assert value.shape == (3, 1) and torch.isfinite(value).all()
    value.sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)


def test_worker_type_and_zone_are_inputs():
    net = SARLValueNet()
    robot_state, workers, mask = crowd(2, n=3, active=1.0)
    other = workers.clone()
    other[..., 7:] = torch.tensor([0.0, 0.0, 1.0, 0.4])  # type one-hot and zone columns
    assert not torch.allclose(net(robot_state, workers, mask), net(robot_state, other, mask))


# -- TorchRL wrappers --------------------------------------------------------------------------
@pytest.mark.parametrize("agent", [(1,), ()])
def test_value_and_qvalue_modules(agent):
    td = robot_td(3, agent)
    assert make_value_module()(td)["robot", "state_value"].shape == (3, *agent, 1)
    assert make_qvalue_module()(td)["robot", "action_value"].shape == (3, *agent, 81)


def _specs(agent):
    leaf = Categorical(81, shape=agent)
    return [
        Composite(robot=Composite(action=leaf, shape=agent)),  # full_action_spec_unbatched
        Composite(action=leaf),  # the group's own
        leaf,
    ]


@pytest.mark.parametrize("agent", [(1,), ()])
@pytest.mark.parametrize("which", [0, 1, 2])
def test_qvalue_actor_is_greedy_and_in_spec(agent, which):
    spec = _specs(agent)[which]
    actor = make_qvalue_actor(spec)
    td = actor(robot_td(4, agent))
    action, values = td["robot", "action"], td["robot", "action_value"]
    assert action.shape == (4, *agent) and action.dtype == torch.int64
    assert torch.equal(action, values.argmax(-1))
    assert td["robot", "chosen_action_value"].shape == (4, *agent, 1)
    group = group_action_spec(spec)
    assert group["robot", "action"].is_in(action[0])
    # Arbitrary extra leading dims (e.g. [B, T]).
    td2 = robot_td(6, agent).reshape(2, 3)
    assert actor(td2)["robot", "action"].shape == (2, 3, *agent)


def test_qvalue_actor_batched_and_one_hot_specs():
    # A batched env's full spec ([B] in front) and a OneHot leaf both work.
    batched = Composite(
        robot=Composite(action=Categorical(81, shape=(4, 1)), shape=(4, 1)), shape=(4,)
    )
    td = make_qvalue_actor(batched)(robot_td(4, (1,)))
    assert td["robot", "action"].shape == (4, 1)
    one_hot = Composite(robot=Composite(action=OneHot(81, shape=(1, 81)), shape=(1,)))
    td = make_qvalue_actor(one_hot)(robot_td(4, (1,)))
    action = td["robot", "action"]
    assert action.shape == (4, 1, 81) and torch.equal(
        action.sum(-1), torch.ones(4, 1, dtype=action.dtype)
    )
    assert torch.equal(action.argmax(-1), td["robot", "action_value"].argmax(-1))


@pytest.mark.parametrize("agent", [(1,), ()])
def test_categorical_actor(agent):
    spec = _specs(agent)[0]
    actor = make_categorical_actor(spec)
    td = actor(robot_td(5, agent))
    action = td["robot", "action"]
    assert action.shape == (5, *agent) and action.dtype == torch.int64
    assert ((action >= 0) & (action < 81)).all()
    log_prob = td["robot", "action_log_prob"]
    assert log_prob.shape == (5, *agent)
    dist = actor.get_dist(td)
    torch.testing.assert_close(dist.log_prob(action), log_prob)
    torch.testing.assert_close(
        log_prob, torch.log_softmax(td["robot", "logits"], -1).gather(-1, action[..., None])[..., 0]
    )


def test_categorical_actor_one_hot():
    spec = Composite(robot=Composite(action=OneHot(81, shape=(1, 81)), shape=(1,)))
    td = make_categorical_actor(spec)(robot_td(5, (1,)))
    assert td["robot", "action"].shape == (5, 1, 81)
    assert td["robot", "action_log_prob"].shape == (5, 1)


def test_on_casn_env():
    from casn_marl.torchrl import CASNEnv

    env = CASNEnv(2, n_humans=[3, 5], max_humans=5, human_policy="linear", seed=0)
    for actor in (
        make_qvalue_actor(env.full_action_spec_unbatched),
        make_categorical_actor(env.full_action_spec_unbatched),
    ):
        data = env.rollout(3, actor, break_when_any_done=False)
        assert data["robot", "action"].shape == (2, 3, 1)
