"""Checkpoint state of :class:`~casn_marl.torchrl.CASNEnv`: what ``state_dict`` holds and
how ``load_state_dict`` restores it."""

from __future__ import annotations

__all__ = ["STATE_KEYS", "env_state", "load_env_state"]

#: The keys of ``CASNEnv.state_dict()`` (checkpoints written before keep loading).
STATE_KEYS = (
    "world",
    "seed_base",
    "episode_counter",
    "stage",
    "replay",
    "n_humans",
    "terminated",
    "truncated",
    "curriculum",
)
# The per-env tensors, each the env's attribute of the same name with a leading "_".
_PER_ENV = ("stage", "replay", "n_humans", "terminated", "truncated")


def env_state(env) -> dict:
    """The running episodes, the seed counters and the curriculum of ``env``."""
    return {
        "world": env.world.state_dict(),
        "seed_base": env.seed_base,
        "episode_counter": env._episode_counter.clone(),
        **{name: getattr(env, f"_{name}").clone() for name in _PER_ENV},
        "curriculum": None if env.curriculum is None else env.curriculum.state_dict(),
    }


def load_env_state(env, state: dict, strict: bool = True) -> None:
    """Restore :func:`env_state` into ``env`` (see ``CASNEnv.load_state_dict``); nothing
    changes before the checks pass."""
    expected = set(STATE_KEYS)
    if not isinstance(state, dict):
        raise ValueError(f"state: expected a dict from state_dict(), got {type(state).__name__}")
    missing = sorted(expected - set(state))
    unknown = sorted(set(state) - expected)
    if missing or unknown:
        if not strict:
            return
        raise ValueError(
            f"state: missing key(s) {missing}, unknown key(s) {unknown}; "
            f"expected those of CASNEnv.state_dict()"
        )
    env.world.load_state_dict(state["world"])
    env.seed_base = int(state["seed_base"])
    env._episode_counter = state["episode_counter"].to(env.device).clone()
    for name in _PER_ENV:
        setattr(env, f"_{name}", state[name].to(env.device).clone())
    if env.curriculum is not None and state["curriculum"] is not None:
        env.curriculum.load_state_dict(state["curriculum"])
    env._resume_pending = True
