"""The site trainer file (``trainers/casn-site.toml``) and ``env.world.layout`` through the
training configuration, its env and a tiny run whose curriculum changes the layout."""

from __future__ import annotations

import pytest

from casn_marl.checks import ConfigError
from casn_marl.training.envs import make_env
from casn_marl.training.loading import load_config

SITE = "trainers/casn-site.toml"


@pytest.mark.slow
def test_the_site_trainer_file_trains_casn_trpo_through_the_sites_curriculum():
    cfg = load_config(SITE)
    assert (cfg.learner, cfg.reward, cfg.algo) == ("trpo", "casn", "casn-trpo")
    assert cfg.env.curriculum == "curricula/sites.toml"
    assert cfg.env.world["layout"] == "site"
    assert cfg.env.world["robot_action_mask"] is True
    assert cfg.collector.num_envs >= 1024
    assert cfg.eval.n_humans == [10]
    env = make_env(cfg, num_envs=2)
    assert env.config.layout == "site"
    assert env.curriculum.name == "sites"
    assert [c.layout for c in env._stage_configs] == list(env.curriculum.layouts())


def test_env_world_layout_reaches_the_env_and_is_checked_on_load(tmp_path):
    cfg = load_config("trainers/trpo.toml", {"env.world.layout": "corridor"})
    assert make_env(cfg, num_envs=2).config.layout == "corridor"
    with pytest.raises(ConfigError, match=r"trpo\.toml: env\.world\.layout: 'hall' is neither"):
        load_config("trainers/trpo.toml", {"env.world.layout": "hall"})
    bad = tmp_path / "bad.toml"
    bad.write_text("bounds = [0.0]\n")
    with pytest.raises(ConfigError, match=rf"env\.world\.layout: {bad}: bounds"):
        load_config("trainers/trpo.toml", {"env.world.layout": str(bad)})


@pytest.mark.slow
def test_a_tiny_run_through_a_curriculum_of_layouts(tmp_path):
    """Two tiny stages, corridor then room: the run is promoted by frames, its episodes
    play both layouts, and the policy file records the run's world layout."""
    from torchrl.modules import MaskedCategorical

    from casn_marl.robot_policies import load_policy, policy_file, resolve_policy
    from casn_marl.training import train

    curriculum = tmp_path / "tiny_sites.toml"
    curriculum.write_text(
        "[defaults]\nmax_frames = 32\n"
        "[[stage]]\nlayout = 'corridor'\nn_humans = 2\n"
        "[[stage]]\nlayout = 'room'\nn_humans = 3\n"
    )
    cfg = load_config(
        SITE,
        {
            "frames": 128,
            "env.curriculum": str(curriculum),
            "env.max_humans": 4,
            "env.n_humans": 3,
            "env.human_policy": "linear",
            "env.world": {
                "layout": "corridor",
                "time_limit": 3.0,
                "timeout_margin": 0.0,
                "robot_action_mask": True,
            },
            "collector.num_envs": 4,
            "collector.frames_per_batch": 32,
            "imitation.episodes": 0,
            "eval.episodes": 0,
            "optim.value_minibatch_size": 16,
        },
    )
    result = train(cfg, tmp_path / "run", progress=False)
    assert result.frames >= 128
    assert result.env.curriculum.stage == 1
    assert result.env.episode_layouts == ["room"] * 4  # 3 s episodes: all reset since
    policy = resolve_policy(str(tmp_path / "run"))
    assert policy.trained_world()["layout"] == "corridor"
    # Trained among its safe actions: it is rebuilt masked, and tested in a masked world.
    assert policy.trained_world()["robot_action_mask"] is True
    actor, _ = load_policy(policy_file(str(tmp_path / "run")))
    assert actor.module[1].distribution_class is MaskedCategorical
