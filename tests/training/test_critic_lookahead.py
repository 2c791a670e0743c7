"""``play = "lookahead"``: an actor-critic policy played by one step of lookahead on its
critic, the actor's log-probabilities as a prior, over the actions its mask allows.

Pinned here: the lookahead's candidates score exactly what the full lookahead scores
them; the prior's two ends are the critic's argmax and the actor's mode; the chosen
action is always one the mask allows; actor-critic runs save their critic and are
played by their record's ``eval.play``; and every wrong use is one clear error."""

from __future__ import annotations

import json

import pytest
import torch
from tiny_runs import TINY_BATCH, tiny_config
from torchrl.data import Categorical, Composite

from casn_marl.algorithms.critic_lookahead import critic_lookahead
from casn_marl.algorithms.sarl import sarl_lookahead
from casn_marl.checkpoint import load_checkpoint, save_checkpoint
from casn_marl.config import CrowdConfig
from casn_marl.evaluation import evaluate
from casn_marl.models import make_categorical_actor, make_value_module
from casn_marl.robot_policies import observation_td, resolve_policy
from casn_marl.training import train
from casn_marl.training.base import ConfigError
from casn_marl.world import CrowdWorld, worker_row_dim

SPEC = Composite(robot=Composite(action=Categorical(81, shape=(1,)), shape=(1,)))


def _site_world(b=24, seed=0):
    cfg = CrowdConfig(n_humans=8, layout="site", robot_action_mask=True,
                      robot_action_mask_zones=True)  # fmt: skip
    world = CrowdWorld(cfg, b)
    world.reset(torch.arange(b) + 1000 + seed)
    return world


def _networks(seed=0):
    torch.manual_seed(seed)
    k = worker_row_dim(True)
    actor = make_categorical_actor(SPEC, worker_dim=k, action_mask=True)
    critic = make_value_module(worker_dim=k)
    return actor.eval(), critic.eval()


def _masked_logits(actor, world):
    td = actor(observation_td(world))
    mask = world.robot_observation()["action_mask"]
    return torch.where(mask, td.get(("robot", "logits"))[:, 0], -torch.inf), mask


def test_candidates_score_what_the_full_lookahead_scores_them():
    world = _site_world()
    _, critic = _networks()
    full = sarl_lookahead(world, critic, 0.9, terminal_scores="reward")
    g = torch.Generator().manual_seed(3)
    picked = torch.rand(world.batch_size, 81, generator=g) < 0.3
    picked[0] = False  # an env with no candidate scores them all
    some = sarl_lookahead(world, critic, 0.9, terminal_scores="reward", candidates=picked)
    picked[0] = True
    assert torch.equal(some.scores[picked], full.scores[picked])
    assert torch.isneginf(some.scores[~picked]).all()
    assert picked[torch.arange(world.batch_size), some.action].all()
    assert torch.equal(some.worker_velocity, full.worker_velocity)
    # All actions as candidates: the default, bit for bit.
    every = sarl_lookahead(world, critic, 0.9, terminal_scores="reward",
                           candidates=torch.ones_like(picked))  # fmt: skip
    assert torch.equal(every.scores, full.scores) and torch.equal(every.action, full.action)


def test_the_prior_goes_from_the_critics_argmax_to_the_actors_mode():
    world = _site_world()
    actor, critic = _networks()
    logits, mask = _masked_logits(actor, world)
    assert (~mask).any(), "the site's shield should leave some actions out"
    look = sarl_lookahead(world, critic, 0.9, terminal_scores="reward", candidates=mask)
    at_zero = critic_lookahead(world, actor, critic, 0.9, prior=0.0)
    assert torch.equal(at_zero.action, look.action)
    assert torch.equal(at_zero.scores, look.scores)
    dominated = critic_lookahead(world, actor, critic, 0.9, prior=1e6)
    assert torch.equal(dominated.action, logits.argmax(-1))
    # In between, a weighted sum of the two, over the allowed actions only.
    mid = critic_lookahead(world, actor, critic, 0.9, prior=0.05)
    expected = look.scores + 0.05 * torch.where(mask, logits.log_softmax(-1), 0.0)
    assert torch.allclose(mid.scores[mask], expected[mask])
    assert mask[torch.arange(world.batch_size), mid.action].all()
    with pytest.raises(ValueError, match="prior must be >= 0"):
        critic_lookahead(world, actor, critic, 0.9, prior=-1.0)


def test_played_among_its_allowed_actions_on_the_site():
    actor, critic = _networks(1)
    world = _site_world(b=16, seed=50)
    steps = 0
    while not world.done.all() and steps < 20:
        r = critic_lookahead(world, actor, critic, 0.9)
        mask = world.robot_observation()["action_mask"]
        assert mask[torch.arange(16), r.action].all()
        world.step(r.action, worker_velocity=r.worker_velocity)
        steps += 1
    assert steps > 0


@pytest.fixture(scope="module")
def trpo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lookahead") / "r"
    train(tiny_config("casn-trpo", frames=TINY_BATCH), out, progress=False)
    return out


def test_an_actor_critic_run_saves_its_critic_and_plays_by_its_record(trpo_run, tmp_path):
    blob = load_checkpoint(trpo_run / "policy.pt")
    ck = load_checkpoint(trpo_run / "checkpoint.pt")
    assert set(blob["critic_state_dict"]) == set(ck["critic"])
    assert all(torch.equal(blob["critic_state_dict"][k], ck["critic"][k]) for k in ck["critic"])
    assert resolve_policy(str(trpo_run)).name == "CASN-TRPO"  # eval.play defaults to actor
    looked = resolve_policy(str(trpo_run), "lookahead")
    assert looked.name == "CASN-TRPO (lookahead)"
    res = evaluate(looked, n_humans=3, episodes=4, **looked.trained_world())
    assert res.summary["episodes"] == 4
    # The record's eval.play decides when none is asked for, with its prior.
    record = json.loads(blob["run"])
    record["eval"].update(play="lookahead", lookahead_prior=0.25)
    save_checkpoint(tmp_path / "policy.pt", dict(blob, run=json.dumps(record)))
    assert resolve_policy(str(tmp_path)).name == "CASN-TRPO (lookahead)"
    assert resolve_policy(str(tmp_path), "actor").name == "CASN-TRPO"


def test_a_lookahead_needs_a_critic_and_a_known_play(trpo_run, tmp_path):
    blob = load_checkpoint(trpo_run / "policy.pt")
    bare = {k: v for k, v in blob.items() if k != "critic_state_dict"}
    save_checkpoint(tmp_path / "policy.pt", bare)
    with pytest.raises(ValueError, match="holds no critic.*play='lookahead' needs one"):
        resolve_policy(str(tmp_path), "lookahead")
    with pytest.raises(ValueError, match="play: unknown 'mode'"):
        resolve_policy(str(trpo_run), "mode")
    with pytest.raises(ValueError, match="'orca' has no critic"):
        resolve_policy("orca", "lookahead")
    with pytest.raises(ValueError, match="holds no critic"):
        resolve_policy("pretrained:casn-trpo", "lookahead")
    wrong = dict(blob, critic_state_dict={"net.0.weight": torch.zeros(2, 2)})
    save_checkpoint(tmp_path / "policy.pt", wrong)
    with pytest.raises(ValueError, match="weights do not fit the critic"):
        resolve_policy(str(tmp_path), "lookahead")
    nan = {k: torch.full_like(v, float("nan")) for k, v in blob["critic_state_dict"].items()}
    save_checkpoint(tmp_path / "policy.pt", dict(blob, critic_state_dict=nan))
    with pytest.raises(ValueError, match="NaN or inf"):
        resolve_policy(str(tmp_path), "lookahead")


def test_eval_play_is_checked_where_the_trainer_file_sets_it():
    assert tiny_config("casn-ppo", **{"eval.play": "lookahead"}).eval.play == "lookahead"
    with pytest.raises(ConfigError, match="eval.play: 'lookahead' plays an actor by its critic"):
        tiny_config("casn-dqn", **{"eval.play": "lookahead"})
    with pytest.raises(ConfigError, match="eval.play: unknown 'greedy'"):
        tiny_config("casn-trpo", **{"eval.play": "greedy"})
    with pytest.raises(ConfigError, match="eval.lookahead_prior"):
        tiny_config("casn-trpo", **{"eval.lookahead_prior": -0.1})


def test_the_shipped_site_model_plays_by_lookahead_on_its_own_critic():
    policy = resolve_policy("pretrained:casn-site")
    assert policy.name == "CASN-TRPO (lookahead)"
    assert resolve_policy("pretrained:casn-site", "actor").name == "CASN-TRPO"
    res = evaluate(policy, n_humans=4, episodes=2, layout="site", **policy.world_config())
    assert res.summary["episodes"] == 2
