"""The paper's value-based DQN trained as CrowdNav: stored TD targets, dropped timeouts,
resume, the lookahead as the collector policy, the warm start, evaluation."""

import json

import pytest
import torch
from tensordict import TensorDict
from tiny_runs import TINY_BATCH as BATCH
from tiny_runs import tiny_config
from torchrl.envs.utils import ExplorationType, set_exploration_type

from casn_marl.algorithms.sarl import CompiledValue, sarl_lookahead, sarl_value_target
from casn_marl.models import make_value_module
from casn_marl.robot_policies import load_policy
from casn_marl.training import train
from casn_marl.training.v_learning import SARLMemory


def _params(result):
    return torch.cat([p.detach().flatten() for p in result.parts["loss"].parameters()])


def _target(result):
    return torch.cat(
        [p.flatten() for p in result.parts["loss"].target_value_network_params.values(True, True)]
    )


def _memory(result):
    rb = result.parts["replay"]
    return rb.storage.get(torch.arange(len(rb)))


@pytest.fixture
def stores(monkeypatch):
    """Record every store: the transitions and the target network's parameters then."""
    records = []
    original = SARLMemory.store

    def store(self, flat):
        if flat.shape[0]:
            records.append(
                (
                    flat.clone(),
                    self.loss.target_value_network_params.clone(),
                    self.loss.value_network_params.clone(),
                )
            )
        original(self, flat)

    monkeypatch.setattr(SARLMemory, "store", store)
    return records


def test_value_learner_trains_and_stores_as_crowdnav(tmp_path, stores):
    cfg = tiny_config("sarl", frames=BATCH * 6)
    result = train(cfg, tmp_path / "r", progress=False)
    loss_log = (tmp_path / "r" / "logs" / "scalars" / "loss_value.csv").read_text().splitlines()
    assert loss_log and all(torch.isfinite(torch.tensor(float(r.split(",")[-1]))) for r in loss_log)
    assert json.loads((tmp_path / "r" / "config.json").read_text())["algo"] == "sarl"
    # The exploration rate follows the episode schedule (10 episodes to 0.1).
    assert float(result.parts["policy"].eps) == pytest.approx(0.1)

    # Every collected transition is stored, dropped (a timeout episode) or still pending.
    memory = result.parts["memory"]
    pending = 0 if memory.pending is None else memory.pending.shape[0]
    assert memory.stored > 0 and memory.dropped > 0
    assert memory.stored + memory.dropped + pending == BATCH * 6 == result.frames
    assert len(result.parts["replay"]) == memory.stored
    stored = torch.cat([flat for flat, _, _ in stores])
    assert not stored.get("next.truncated").any()  # CrowdNav keeps no timeout
    # Only whole episodes enter memory: each stored episode has its last step.
    seeds = stored.get("next.robot.info.episode_seed").reshape(-1)
    done_seeds = seeds[stored.get("next.done").reshape(-1)]
    assert torch.isin(seeds, done_seeds).all()


def test_td_target_is_fixed_at_store_time_with_the_target_net(tmp_path, stores):
    # A copy every 10 episodes (about 3 batches), so some stores see a lagging target.
    cfg = tiny_config("sarl", frames=BATCH * 6, **{"loss.target_update_episodes": 10})
    parts = train(cfg, tmp_path / "r", progress=False)
    assert len(stores) > 1
    net = make_value_module(worker_dim=11)
    expected = []
    for flat, target_params, _ in stores:
        t = flat.unflatten_keys(".")
        target_params.to_module(net)  # an independent copy of the target network then
        obs = t.get(("next", "robot", "observation"))
        y = sarl_value_target(
            t.get(("next", "robot", "reward"))[..., 0],
            {k: obs.get(k) for k in obs.keys()},
            t.get(("next", "robot", "terminated"))[..., 0],
            net,
            gamma=0.9,
            time_step=0.25,
            v_pref=1.0,
        )
        expected.append(y.reshape(-1))
    memory = _memory(parts)
    torch.testing.assert_close(
        memory.get(("robot", "value_target")).reshape(-1), torch.cat(expected)
    )
    # The test tells the networks apart: the target lagged the online net at some store,
    # and it was copied in between.
    assert any(
        not torch.equal(tp.get(k), op.get(k)) for _, tp, op in stores for k in tp.keys(True, True)
    )
    assert any(
        not torch.equal(a[1].get(k), b[1].get(k))
        for a, b in zip(stores, stores[1:])
        for k in a[1].keys(True, True)
    )
    # Terminal transitions (success, collision) store the reward alone.
    flat = torch.cat([f for f, _, _ in stores])
    terminal = flat.get("next.robot.terminated").reshape(-1)
    reward = flat.get("next.robot.reward").reshape(-1)
    assert terminal.any()
    torch.testing.assert_close(
        memory.get(("robot", "value_target")).reshape(-1)[terminal], reward[terminal]
    )


def test_resume_gives_the_same_next_update(tmp_path):
    from casn_marl.checkpoint import load_checkpoint

    straight = train(tiny_config("sarl", frames=BATCH * 5), tmp_path / "a", progress=False)
    train(tiny_config("sarl", frames=BATCH * 3), tmp_path / "b", progress=False)
    state = load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert state["memory"]["pending"]  # episodes spanned the checkpoint
    resumed = train(None, tmp_path / "b", resume=True, progress=False, frames=BATCH * 5)
    assert torch.equal(_params(straight), _params(resumed))
    assert torch.equal(_target(straight), _target(resumed))
    assert resumed.episodes == straight.episodes
    a, b = _memory(straight), _memory(resumed)
    assert torch.equal(a.get(("robot", "value_target")), b.get(("robot", "value_target")))


def test_memory_without_dropping_stores_every_transition(tmp_path):
    cfg = tiny_config("sarl", frames=BATCH, **{"loss.drop_timeouts": False})
    result = train(cfg, tmp_path / "r", progress=False)
    assert len(result.parts["replay"]) == BATCH and result.parts["memory"].pending is None


@pytest.mark.parametrize("timeout_target", ["bootstrap", "zero"])
def test_kept_timeouts_bootstrap_or_end_at_zero(tmp_path, stores, timeout_target):
    # The goal out of reach in 3 s: every episode times out (12 steps of 4 envs).
    changes = {
        "loss.drop_timeouts": False,
        "loss.timeout_target": timeout_target,
        "env.world": {"time_limit": 3.0, "timeout_margin": 0.0},
        "optim.updates_per_frame": 0.0,
    }
    result = train(tiny_config("sarl", frames=BATCH * 2, **changes), tmp_path / "r", progress=False)
    flat = torch.cat([r[0] for r in stores])
    truncated = flat.get("next.truncated").reshape(-1)
    reward = flat.get("next.robot.reward").reshape(-1)
    target = _memory(result).get(("robot", "value_target")).reshape(-1)
    assert truncated.sum() == 4 and not flat.get("next.robot.terminated").any()
    if timeout_target == "zero":
        assert torch.equal(target[truncated], reward[truncated])
    else:  # r + gamma V(s'), V of an untrained net
        assert ((target[truncated] - reward[truncated]).abs() > 1e-6).all()


def test_timeout_target_needs_kept_timeouts():
    from casn_marl.training.config import ConfigError

    with pytest.raises(ConfigError, match="loss.timeout_target: 'zero' needs drop_timeouts"):
        tiny_config("sarl", **{"loss.timeout_target": "zero"})


def test_collector_policy_is_the_lookahead(tmp_path):
    result = train(tiny_config("sarl", frames=BATCH), tmp_path / "r", progress=False)
    env, policy = result.env, result.parts["policy"]
    td = env.reset()
    policy.eps.fill_(1.0)
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # greedy: epsilon ignored
        action = policy(td.clone()).get(("robot", "action"))
    greedy = sarl_lookahead(env.world, result.actor, 0.9).greedy_action
    assert action.shape == (4, 1) and torch.equal(action[:, 0], greedy)
    torch.manual_seed(0)
    explored = policy(td.clone()).get(("robot", "action"))[:, 0]  # eps = 1: uniform
    torch.manual_seed(0)
    assert torch.equal(explored, sarl_lookahead(env.world, result.actor, 0.9, epsilon=1.0).action)


@pytest.mark.slow
def test_compile_lookahead_reaches_collection_and_the_saved_policy(tmp_path, monkeypatch):
    import casn_marl.algorithms.sarl
    from casn_marl.checkpoint import load_checkpoint
    from casn_marl.robot_policies import resolve_policy

    cfg = tiny_config("sarl", frames=2 * BATCH, **{"loss.compile_lookahead": True})
    result = train(cfg, tmp_path / "r", progress=False)
    policy = result.parts["policy"]
    assert isinstance(policy.scorer, CompiledValue) and policy.scorer.failed is None
    assert policy.scorer.net is result.actor.module  # the trained parameters, not a copy
    plain = train(tiny_config("sarl", frames=BATCH), tmp_path / "plain", progress=False)
    assert not isinstance(plain.parts["policy"].scorer, CompiledValue)
    assert policy.state_dict().keys() == plain.parts["policy"].state_dict().keys()
    saved = list(_keys(load_checkpoint(tmp_path / "r" / "checkpoint.pt")))
    assert saved and not any("_orig_mod" in k for k in saved)  # no compiled module saved
    scorers = []
    original = casn_marl.algorithms.sarl.sarl_lookahead
    monkeypatch.setattr(
        casn_marl.algorithms.sarl,
        "sarl_lookahead",
        lambda world, net, **kw: scorers.append(net) or original(world, net, **kw),
    )
    for run, compiled in (("r", True), ("plain", False)):  # evaluated as it trained
        resolve_policy(str(tmp_path / run))(result.env.world)
        assert isinstance(scorers.pop(), CompiledValue) is compiled


def _keys(tree, prefix=""):
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield f"{prefix}{k}"
            yield from _keys(v, f"{prefix}{k}.")


@pytest.mark.parametrize("rule", ["bootstrap", "reward"])
def test_lookahead_terminal_reaches_collection_and_the_saved_policy(tmp_path, monkeypatch, rule):
    import casn_marl.algorithms.sarl
    import casn_marl.training.v_learning
    from casn_marl.robot_policies import resolve_policy

    seen = []
    original = casn_marl.algorithms.sarl.sarl_lookahead

    def spy(*args, **kwargs):
        seen.append(kwargs.get("terminal_scores", "bootstrap"))
        return original(*args, **kwargs)

    monkeypatch.setattr(casn_marl.training.v_learning, "sarl_lookahead", spy)
    cfg = tiny_config("sarl", frames=BATCH, **{"loss.lookahead_terminal": rule})
    result = train(cfg, tmp_path / "r", progress=False)
    assert seen and set(seen) == {rule}  # every collection step
    seen.clear()
    monkeypatch.setattr(casn_marl.algorithms.sarl, "sarl_lookahead", spy)
    policy = resolve_policy(str(tmp_path / "r"))
    action, _ = policy(result.env.world)
    assert seen == [rule] and action.shape == (result.env.world.batch_size,)


def test_warm_start_regresses_the_returns_and_keeps_the_demonstrations(tmp_path):
    # frames=BATCH: one batch, with no gradient step (updates_per_frame 0), so the saved
    # value network is the clone itself.
    changes = {"imitation.episodes": 4, "imitation.epochs": 3, "optim.updates_per_frame": 0.0}
    fresh = train(tiny_config("sarl", frames=BATCH, **{"optim.updates_per_frame": 0.0}),
                  tmp_path / "f", progress=False)  # fmt: skip
    result = train(tiny_config("sarl", frames=BATCH, **changes), tmp_path / "r", progress=False)
    assert not torch.equal(_params(fresh), _params(result))
    assert torch.equal(_target(result), _params(result))  # the target starts from the clone
    memory = _memory(result)
    assert len(result.parts["replay"]) > result.parts["memory"].stored  # demonstrations in
    assert memory.get(("robot", "value_target")).abs().max() <= 1.0  # returns in [-0.25, 1]


def test_trained_run_round_trips_and_evaluates(tmp_path):
    from casn_marl.cli import main

    result = train(tiny_config("sarl", frames=BATCH * 2), tmp_path / "r", progress=False)
    actor, meta = load_policy(tmp_path / "r" / "policy.pt")
    assert meta["learner"] == "value"
    saved = TensorDict.from_module(result.actor)
    loaded = TensorDict.from_module(actor)
    assert all(torch.equal(saved.get(k), loaded.get(k)) for k in saved.keys(True, True))
    assert (
        main(
            [
                "evaluate",
                "--policy",
                str(tmp_path / "r"),
                "--n-humans",
                "3",
                "--episodes",
                "4",
                "--json",
                str(tmp_path / "e.json"),
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 4


def test_adam_optimizer_is_used_and_resumes(tmp_path):
    from casn_marl.checkpoint import load_checkpoint

    adam = {"optim.optimizer": "adam", "optim.lr": 1e-3}
    straight = train(tiny_config("sarl", frames=BATCH * 4, **adam), tmp_path / "a", progress=False)
    train(tiny_config("sarl", frames=BATCH * 2, **adam), tmp_path / "b", progress=False)
    optim = load_checkpoint(tmp_path / "b" / "checkpoint.pt")["optim"]
    moments = list(optim["state"].values())
    assert moments and all({"exp_avg", "exp_avg_sq"} <= set(s) for s in moments)
    assert "momentum" not in optim["param_groups"][0]  # not SGD's
    resumed = train(None, tmp_path / "b", resume=True, progress=False, frames=BATCH * 4)
    assert torch.equal(_params(straight), _params(resumed))
    sgd = train(tiny_config("sarl", frames=BATCH * 4), tmp_path / "s", progress=False)
    assert not torch.equal(_params(straight), _params(sgd))


def test_a_policy_file_with_an_unknown_lookahead_rule_is_refused(tmp_path):
    from casn_marl.checkpoint import load_checkpoint, save_checkpoint
    from casn_marl.robot_policies import resolve_policy

    train(tiny_config("sarl", frames=BATCH), tmp_path / "r", progress=False)
    blob = load_checkpoint(tmp_path / "r" / "policy.pt")
    run = json.loads(blob["run"])
    run["loss"]["lookahead_terminal"] = "zero"
    blob["run"] = json.dumps(run)
    save_checkpoint(tmp_path / "bad.pt", blob)
    # The run record is validated as a trainer file: the field and the value are named.
    with pytest.raises(ValueError, match=r"bad\.pt: run: loss\.lookahead_terminal: unknown 'zero'"):
        resolve_policy(str(tmp_path / "bad.pt"))
