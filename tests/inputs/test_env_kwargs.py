"""Env kwargs that raised something other than a clear ValueError (issue 38, defect 3): each
is refused naming the argument, before anything is allocated or changed."""

from __future__ import annotations

import pytest
import torch

from casn_marl.torchrl import CASNEnv
from casn_marl.world import CrowdWorld

#: A CUDA device no machine here has.
ABSENT_CUDA = f"cuda:{torch.cuda.device_count() + 7}"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(time_limit=1e308), r"^time_limit: .*<= 10000"),
        (dict(time_step=1e-300), r"^time_step: .*>= 0.001"),
        (dict(robot_radius=1e39), r"^robot_radius: .*<= 10"),
        (dict(num_envs=10**9), r"^num_envs: expected at most 1048576 envs"),
        (dict(num_envs=2**16, max_humans=1000, n_humans=5), r"^num_envs: 65536 envs x 1000"),
        (dict(device=ABSENT_CUDA), rf"^device: '{ABSENT_CUDA}' asked for, but torch sees"),
        (dict(device="tpu:0"), r"^device: "),
    ],
)
def test_bad_env_kwargs_raise_a_value_error_naming_them(kwargs, message):
    kwargs = {"num_envs": 2, **kwargs}
    with pytest.raises(ValueError, match=message):
        CASNEnv(**kwargs)


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_cuda_is_refused_by_the_env_and_the_world():
    with pytest.raises(ValueError, match=r"^device: 'cuda' asked for, but torch sees no CUDA"):
        CASNEnv(2, device="cuda")
    with pytest.raises(ValueError, match=r"^device: 'cuda' asked for"):
        CrowdWorld(batch_size=2, device="cuda")


def test_reset_with_crowds_refuses_an_env_id_out_of_range_with_the_state_unchanged():
    crowd = {"robot": {"position": [0.0, -4.0], "goal": [0.0, 4.0]}, "workers": []}
    env = CASNEnv(2, n_humans=1, seed=0)
    env.reset()
    before = env.state_dict()
    for ids in ([5], [-1], [0, 0]):
        with pytest.raises(ValueError, match=r"^env_ids: "):
            env.reset_with_crowds([crowd] * len(ids), env_ids=ids)
    after = env.state_dict()
    assert torch.equal(before["episode_counter"], after["episode_counter"])
    assert all(torch.equal(v, after["world"][k]) for k, v in before["world"].items())


def test_a_world_beyond_the_slot_limit_is_refused_before_allocating():
    with pytest.raises(ValueError, match=r"^batch_size: 100000 envs x 1000 worker slots"):
        CrowdWorld(batch_size=100_000, n_humans=5, max_humans=1000)


@pytest.mark.parametrize("device", [ABSENT_CUDA, "nope"])
def test_evaluate_and_trainer_devices_are_checked(tmp_path, capsys, device):
    from casn_marl.cli import main
    from casn_marl.training.loading import ConfigError, load_config

    assert main(["evaluate", "--policy", "orca", "--cases", "1", "--device", device]) == 2
    err = capsys.readouterr().err
    assert "--device: " in err and len(err.strip().splitlines()) == 1, err
    with pytest.raises(ConfigError, match=r"trainers/ppo.toml: collector.device: "):
        load_config("trainers/ppo.toml", {"collector.device": device})
    out = tmp_path / "run"
    assert main(["train", "--set", f"collector.device={device}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "collector.device" in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()
