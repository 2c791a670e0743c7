"""Policy-gradient trainers (TRPO, PPO): they train and log, TRPO keeps its trust region on
CASNEnv, the saved policy acts, the warm start clones ORCA, and resume equals a straight run."""

import json
import math

import pytest
import torch
from torch.distributions import kl_divergence
from torchrl.envs.utils import ExplorationType, set_exploration_type

from casn_marl.training.common import step_gamma
from casn_marl.training.config import RunConfig
from casn_marl.training.ppo import build_ppo
from casn_marl.training.run import load_policy, train
from casn_marl.training.trpo import build_trpo

# As tests/test_training.py's TINY run: 4 envs of 3 workers, 3 s episodes, 32-frame batches.
TINY = dict(
    curriculum=None,
    n_humans=3,
    max_humans=4,
    num_envs=4,
    frames_per_batch=32,
    batch_size=16,
    human_policy="linear",
    checkpoint_every=1,
    episodes=10_000,
    value_epochs=1,
    ppo_epochs=2,  # PPO: two epochs of two minibatches per batch
    world={"time_limit": 3.0, "timeout_margin": 0.0},
)
BATCH = TINY["frames_per_batch"]
BUILD = {"trpo": build_trpo, "ppo": build_ppo}
LOSS_KEYS = {
    "trpo": ("loss_objective", "loss_critic", "kl"),
    "ppo": ("loss_objective", "loss_critic", "loss_entropy"),
}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One intra-op thread: on these tiny batches a second one only contends, and on a busy
    2-core machine TRPO's many small backward passes then run ~100x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _flat(module):
    return torch.cat([p.detach().flatten() for p in module.parameters()])


def _params(parts):
    return _flat(parts["loss"])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One short run per algorithm (3 batches), shared by the tests that only read it."""
    runs = {}

    def get(algo):
        if algo not in runs:
            out = tmp_path_factory.mktemp(algo)
            parts = train(RunConfig(algo=algo, frames=BATCH * 3, **TINY), out, progress=False)
            runs[algo] = parts, out
        return runs[algo]

    return get


@pytest.mark.parametrize("algo", ["casn-trpo", "trpo", "ppo"])
def test_policy_learner_trains_and_logs_the_metrics(algo, trained, tmp_path):
    parts, out = trained(algo)
    run = parts["run"]
    after = _params(parts)
    assert torch.isfinite(after).all()
    fresh = BUILD[run.learner](run, tmp_path / "fresh", progress_bar=False)
    assert not torch.equal(_params(fresh), after)  # it learned something

    log = parts["trainer"]._log_dict
    assert len(log["optim_steps"]) == 3  # one optimisation phase per collected batch
    steps_per_batch = 1 if run.learner == "trpo" else run.ppo_epochs * BATCH // run.batch_size
    assert parts["trainer"]._optim_count == 3 * steps_per_batch
    for key in LOSS_KEYS[run.learner]:
        assert log[key] and all(math.isfinite(float(v)) for v in log[key]), key
    # Episodes finished inside the run: the rolling paper metrics reached the log.
    assert parts["episode_log"].episodes > 0
    assert {"episodes", "train/success_rate", "train/violation_freq_small"} <= set(log)
    rows = (out / "episodes.csv").read_text().splitlines()
    assert rows[0].startswith("episode,wall_s,stage,n_humans,success")
    assert len(rows) == 1 + parts["episode_log"].episodes
    assert json.loads((out / "config.json").read_text())["algo"] == algo
    if run.learner == "trpo":
        assert all(float(kl) <= run.max_kl + 1e-6 for kl in log["kl"])


def test_trpo_update_stays_in_the_trust_region_on_casn_env(tmp_path):
    """KL(old || new) measured independently of the updater, on each real batch."""
    run = RunConfig(algo="casn-trpo", frames=BATCH * 3, max_kl=0.002, **TINY)
    parts = build_trpo(run, tmp_path, progress_bar=False)
    actor, trainer = parts["actor"], parts["trainer"]
    old, kls = {}, []

    def before_step(batch):
        with torch.no_grad():
            old["logits"] = actor.get_dist(batch).logits.clone()
        return batch

    def after_step(batch):
        with torch.no_grad():
            old_dist = torch.distributions.Categorical(logits=old["logits"])
            kls.append(float(kl_divergence(old_dist, actor.get_dist(batch)).mean()))

    trainer.register_op("process_optim_batch", before_step)
    trainer.register_op("post_optim_log", after_step)
    trainer.train()
    assert len(kls) == 3
    assert all(kl <= run.max_kl + 1e-6 for kl in kls), kls
    assert max(kls) > 0  # the policy did move
    torch.testing.assert_close(torch.tensor(kls), torch.tensor(trainer._log_dict["kl"]))


@pytest.mark.parametrize("algo", ["trpo", "ppo"])
def test_saved_policy_acts_on_casn_env(algo, trained):
    parts, out = trained(algo)
    actor, meta = load_policy(out / "policy.pt")
    assert meta["learner"] == algo
    trained_state = parts["actor"].state_dict()
    assert all(torch.equal(v, trained_state[k]) for k, v in actor.state_dict().items())

    env = parts["env"]
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        action = actor(td.clone()).get(("robot", "action"))
        expected = parts["actor"](td.clone()).get(("robot", "action"))
    assert action.shape == (env.batch_size[0], 1) and action.dtype == torch.int64
    assert ((action >= 0) & (action < 81)).all()
    assert torch.equal(action, expected)
    stepped = env.step(td.set(("robot", "action"), action))
    assert stepped["next", "robot", "reward"].shape == (env.batch_size[0], 1, 1)


@pytest.mark.parametrize("algo", ["trpo", "ppo"])
def test_warm_start_clones_orca_into_policy_and_value(algo, tmp_path):
    run = RunConfig(algo=algo, frames=BATCH, imitation_episodes=4, imitation_epochs=1, **TINY)
    parts = BUILD[algo](run, tmp_path / "r", progress_bar=False)
    fresh = BUILD[algo](run, tmp_path / "fresh", progress_bar=False)
    parts["warm_start"](run, step_gamma(run))
    for name in ("actor", "value"):  # both networks were fitted to the demonstrations
        assert not torch.equal(_flat(parts[name]), _flat(fresh[name])), name
    assert all(p.grad is None for p in parts["loss"].parameters())  # no stale gradients


@pytest.mark.parametrize("algo", ["trpo", "ppo"])
def test_resume_gives_the_same_next_update(algo, trained, tmp_path):
    straight, _ = trained(algo)
    train(RunConfig(algo=algo, frames=BATCH * 2, **TINY), tmp_path / "b", progress=False)
    resumed = train(None, tmp_path / "b", resume=True, progress=False, frames=BATCH * 3)
    assert torch.equal(_params(straight), _params(resumed))
    assert torch.equal(
        torch.cat([s.flatten() for s in _adam_moments(straight)]),
        torch.cat([s.flatten() for s in _adam_moments(resumed)]),
    )
    assert resumed["episode_log"].episodes == straight["episode_log"].episodes


def _adam_moments(parts):
    state = parts["optimizer"].state_dict()["state"]
    return [s[k] for s in state.values() for k in ("exp_avg", "exp_avg_sq")]
