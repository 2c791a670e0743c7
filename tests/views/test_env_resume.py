"""CASNEnv's state_dict / load_state_dict continue the episodes exactly: a restored env's
outputs are the uninterrupted env's, bit for bit, from the first one on."""

import pytest
import torch

from casn_marl.torchrl import CASNEnv


def _actions(t: int, b: int) -> torch.Tensor:
    return torch.randint(0, 81, (b, 1), generator=torch.Generator().manual_seed(t))


def _play(env, td, steps: range) -> tuple:
    """Step as a collector does (``step_and_maybe_reset``): the outputs and the carrier."""
    outs = []
    for t in steps:
        td.set(("robot", "action"), _actions(t, env.num_envs))
        out, td = env.step_and_maybe_reset(td)
        outs.append(out.clone())
    return outs, td


# 6 steps: no episode has ended; 40: some envs were just reset, the others run on.
@pytest.mark.parametrize("stop", [6, 40])
def test_a_restored_env_continues_bit_for_bit(stop):
    kw = dict(num_envs=6, n_humans=4, max_humans=5, human_policy="linear", seed=3)
    kw["time_limit"] = 5.0
    env = CASNEnv(**kw)
    _, carrier = _play(env, env.reset(), range(stop))
    state = env.state_dict()
    straight, _ = _play(env, carrier.clone(), range(stop, stop + 30))

    restored = CASNEnv(**kw)
    restored.load_state_dict(state)
    first = restored.reset()  # what a resumed collector's first reset returns
    for key in carrier.exclude(("robot", "action")).keys(True, True):
        assert torch.equal(first.get(key), carrier.get(key)), key
    assert bool((first.get(("robot", "info", "min_separation")) > 0).all())
    resumed, _ = _play(restored, first, range(stop, stop + 30))
    for t, (a, b) in enumerate(zip(straight, resumed, strict=True)):
        for key in a.keys(True, True):
            assert torch.equal(a.get(key), b.get(key)), (stop + t, key)


def test_a_state_without_its_last_step_still_loads():
    """Checkpoints written before ``last_step`` existed keep loading."""
    env = CASNEnv(2, n_humans=3, max_humans=3, human_policy="linear", seed=0)
    env.reset()
    state = env.state_dict()
    del state["last_step"]
    other = CASNEnv(2, n_humans=3, max_humans=3, human_policy="linear", seed=0)
    other.load_state_dict(state)
    first = other.reset()  # continues the restored episodes
    assert torch.equal(other.world.position, env.world.position)
    assert torch.equal(first.get(("robot", "observation", "workers")),
                       env._last_output.get(("robot", "observation", "workers")))  # fmt: skip
    bad = dict(env.state_dict(), last_step={"info": {}, "episode": {}})
    with pytest.raises(ValueError, match="last_step.info"):
        other.load_state_dict(bad)
