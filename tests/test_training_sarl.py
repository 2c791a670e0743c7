"""SARL trained as CrowdNav: stored TD targets, dropped timeouts, resume, evaluation."""

import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from casn_marl.algorithms.sarl import sarl_lookahead, sarl_value_target
from casn_marl.models import make_value_module
from casn_marl.training.common import step_gamma
from casn_marl.training.config import RunConfig
from casn_marl.training.run import load_policy, train
from casn_marl.training.sarl import SARLMemory, build_sarl

# tests/test_training.py's TINY, with the robot's goal 1.5 m away: every episode would
# otherwise time out within 3 s, and SARL stores no timeout episode.
TINY = dict(
    curriculum=None,
    n_humans=3,
    max_humans=4,
    num_envs=4,
    frames_per_batch=32,
    batch_size=16,
    optim_steps_per_batch=2,
    human_policy="linear",
    eps_decay_episodes=10,
    target_update_episodes=2,
    checkpoint_every=1,
    buffer_size=1000,
    episodes=10_000,
    world={"time_limit": 3.0, "timeout_margin": 0.0, "robot_goal": [0.0, -2.5]},
)
BATCH = 32


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One intra-op thread: on these tiny batches a second one only contends (a busy
    2-core machine then runs them tens of times slower)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _params(parts):
    return torch.cat([p.detach().flatten() for p in parts["loss"].parameters()])


def _target(parts):
    return torch.cat(
        [p.flatten() for p in parts["loss"].target_value_network_params.values(True, True)]
    )


def _memory(parts):
    rb = parts["replay_buffer"]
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


def test_sarl_trains_and_logs(tmp_path, stores):
    run = RunConfig(algo="sarl", frames=BATCH * 6, **TINY)
    before = _params(build_sarl(run, tmp_path / "fresh", progress_bar=False))
    parts = train(run, tmp_path / "r", progress=False)
    after = _params(parts)
    assert torch.isfinite(after).all() and not torch.equal(before, after)
    log = parts["trainer"]._log_dict
    assert torch.isfinite(torch.as_tensor(log["loss_value"])).all()
    rows = (tmp_path / "r" / "episodes.csv").read_text().splitlines()
    assert rows[0].startswith("episode,wall_s,stage,n_humans,success") and len(rows) > 1
    assert json.loads((tmp_path / "r" / "config.json").read_text())["algo"] == "sarl"
    # The exploration rate follows the episode schedule (10 episodes to 0.1).
    assert float(parts["policy"].eps) == pytest.approx(0.1)

    # Every collected transition is stored, dropped (a timeout episode) or still pending.
    memory = parts["memory"]
    pending = 0 if memory.pending is None else memory.pending.shape[0]
    assert memory.stored > 0 and memory.dropped > 0
    assert (
        memory.stored + memory.dropped + pending == BATCH * 6 == parts["trainer"].collected_frames
    )
    assert len(parts["replay_buffer"]) == memory.stored
    stored = torch.cat([flat for flat, _, _ in stores])
    assert not stored.get("next.truncated").any()  # CrowdNav keeps no timeout
    # Only whole episodes enter memory: each stored episode has its last step.
    seeds = stored.get("next.robot.info.episode_seed").reshape(-1)
    done_seeds = seeds[stored.get("next.done").reshape(-1)]
    assert torch.isin(seeds, done_seeds).all()


def test_td_target_is_fixed_at_store_time_with_the_target_net(tmp_path, stores):
    # A copy every 10 episodes (about 3 batches), so some stores see a lagging target.
    run = RunConfig(algo="sarl", frames=BATCH * 6, **{**TINY, "target_update_episodes": 10})
    parts = train(run, tmp_path / "r", progress=False)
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
    straight = train(
        RunConfig(algo="sarl", frames=BATCH * 5, **TINY), tmp_path / "a", progress=False
    )
    train(RunConfig(algo="sarl", frames=BATCH * 3, **TINY), tmp_path / "b", progress=False)
    state = torch.load(tmp_path / "b" / "checkpoint" / "state.pt", weights_only=True)
    assert state["hooks"]["sarl_memory"]["pending"]  # episodes spanned the checkpoint
    resumed = train(None, tmp_path / "b", resume=True, progress=False, frames=BATCH * 5)
    assert torch.equal(_params(straight), _params(resumed))
    assert torch.equal(_target(straight), _target(resumed))
    assert resumed["episode_log"].episodes == straight["episode_log"].episodes
    a, b = _memory(straight), _memory(resumed)
    assert torch.equal(a.get(("robot", "value_target")), b.get(("robot", "value_target")))


def test_memory_without_dropping_stores_every_transition(tmp_path):
    run = RunConfig(algo="sarl", frames=BATCH, **TINY)
    parts = build_sarl(run, tmp_path, progress_bar=False, drop_timeouts=False)
    batch = next(iter(parts["collector"]))
    parts["memory"](batch)
    assert len(parts["replay_buffer"]) == batch.numel() and parts["memory"].pending is None


def test_collector_policy_is_the_lookahead(tmp_path):
    parts = build_sarl(RunConfig(algo="sarl", frames=BATCH, **TINY), tmp_path, progress_bar=False)
    env, policy = parts["env"], parts["policy"]
    td = env.reset()
    policy.eps.fill_(1.0)
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # greedy: epsilon ignored
        action = policy(td.clone()).get(("robot", "action"))
    greedy = sarl_lookahead(env.world, parts["actor"], 0.9).greedy_action
    assert action.shape == (4, 1) and torch.equal(action[:, 0], greedy)
    torch.manual_seed(0)
    explored = policy(td.clone()).get(("robot", "action"))[:, 0]  # eps = 1: uniform
    torch.manual_seed(0)
    assert torch.equal(explored, sarl_lookahead(env.world, parts["actor"], 0.9, epsilon=1.0).action)


def test_warm_start_regresses_the_returns_and_keeps_the_demonstrations(tmp_path):
    run = RunConfig(algo="sarl", frames=BATCH, imitation_episodes=4, imitation_epochs=3, **TINY)
    parts = build_sarl(run, tmp_path, progress_bar=False)
    before = _params(parts)
    parts["warm_start"](run, step_gamma(run))
    after = _params(parts)
    assert not torch.equal(before, after)
    assert torch.equal(_target(parts), after)  # the target starts from the clone
    memory = _memory(parts)
    assert len(parts["replay_buffer"]) > 0
    assert memory.get(("robot", "value_target")).abs().max() <= 1.0  # returns in [-0.25, 1]


def test_trained_run_round_trips_and_evaluates(tmp_path):
    from casn_marl.cli import main

    parts = train(RunConfig(algo="sarl", frames=BATCH * 2, **TINY), tmp_path / "r", progress=False)
    actor, meta = load_policy(tmp_path / "r" / "policy.pt")
    assert meta["learner"] == "sarl"
    saved = TensorDict.from_module(parts["actor"])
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
