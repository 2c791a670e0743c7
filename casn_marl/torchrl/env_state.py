"""Checkpoint state of :class:`~casn_marl.torchrl.CASNEnv`: what ``state_dict`` holds and
how ``load_state_dict`` restores it."""

from __future__ import annotations

import torch

from ..metrics import COLLISION_KEYS
from ..world.rules import WORKER_EVENT_KEYS

__all__ = [
    "STATE_KEYS",
    "OPTIONAL_KEYS",
    "CARRIED_INFO_KEYS",
    "CARRIED_WORKER_EVENTS",
    "carried_step",
    "carried_outcomes",
    "env_state",
    "load_env_state",
]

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
    "last_step",
    "source",
)
#: Keys a checkpoint may lack (written before they existed): the last output's ``info``
#: and ``episode`` entries, which the resumed run's first output repeats, and the
#: curriculum stage each episode's config came from (``CASNEnv.episode_layouts``).
OPTIONAL_KEYS = ("last_step", "source")
# The per-env tensors, each the env's attribute of the same name with a leading "_".
_PER_ENV = ("stage", "replay", "n_humans", "terminated", "truncated", "source")


def env_state(env) -> dict:
    """The running episodes, the seed counters and the curriculum of ``env``."""
    return {
        "world": env.world.state_dict(),
        "seed_base": env.seed_base,
        "episode_counter": env._episode_counter.clone(),
        **{name: getattr(env, f"_{name}").clone() for name in _PER_ENV},
        "curriculum": None if env.curriculum is None else env.curriculum.state_dict(),
        "last_step": _cloned(env._last_step),
    }


def _cloned(step: dict | None) -> dict | None:
    """``{"info": {k: [B, ...]}, "episode": {k: [B, ...]}}`` copied (None stays None)."""
    if step is None:
        return None
    return {part: {k: v.clone() for k, v in step[part].items()} for part in ("info", "episode")}


def _checked_step(env, step) -> dict | None:
    """A saved ``last_step`` on ``env``'s device and dtypes, checked against the shapes
    of its outputs' entries (the specs' zeros)."""
    if step is None:
        return None
    info = dict(env._info_zero)
    if env.info_dtype is None:
        info["episode_seed"] = env.world.seed
    want = {"info": info, "episode": env._episode_zero}
    if not isinstance(step, dict) or set(step) != set(want):
        raise ValueError("state: last_step must hold 'info' and 'episode'")
    out = {}
    for part, entries in want.items():
        got = _with_collision_split(step[part], entries)
        if not isinstance(got, dict) or set(got) != set(entries):
            raise ValueError(f"state: last_step.{part} must hold {sorted(entries)}")
        for k, v in got.items():
            if not isinstance(v, torch.Tensor) or v.shape != entries[k].shape:
                raise ValueError(
                    f"state: last_step.{part}.{k}: expected shape {list(entries[k].shape)}"
                )
        out[part] = {k: v.to(entries[k].device, entries[k].dtype).clone() for k, v in got.items()}
    return out


def _with_collision_split(got, entries: dict):
    """``got`` with the collision split (:data:`~casn_marl.metrics.COLLISION_KEYS`) where
    a checkpoint from before it lacks exactly those: only workers could be hit then."""
    if not isinstance(got, dict) or set(entries) - set(got) != set(COLLISION_KEYS):
        return got
    collision = got.get("collision")
    if not isinstance(collision, torch.Tensor):
        return got
    split = {k: torch.zeros_like(collision) for k in COLLISION_KEYS}
    split["collision_worker"] = collision.clone()
    return {**got, **split}


def load_env_state(env, state: dict, strict: bool = True) -> None:
    """Restore :func:`env_state` into ``env`` (see ``CASNEnv.load_state_dict``); nothing
    changes before the checks pass."""
    expected = set(STATE_KEYS)
    if not isinstance(state, dict):
        raise ValueError(f"state: expected a dict from state_dict(), got {type(state).__name__}")
    missing = sorted(expected - set(state) - set(OPTIONAL_KEYS))
    unknown = sorted(set(state) - expected)
    if missing or unknown:
        if not strict:
            return
        raise ValueError(
            f"state: missing key(s) {missing}, unknown key(s) {unknown}; "
            f"expected those of CASNEnv.state_dict()"
        )
    resumed = _checked_step(env, state.get("last_step"))
    env.world.load_state_dict(state["world"])
    env._resumed_step = resumed
    env.seed_base = int(state["seed_base"])
    env._episode_counter = state["episode_counter"].to(env.device).clone()
    for name in _PER_ENV:
        if name in state:  # "source" is absent from older checkpoints: "none" (-1)
            setattr(env, f"_{name}", state[name].to(env.device).clone())
    if env.curriculum is not None and state["curriculum"] is not None:
        env.curriculum.load_state_dict(state["curriculum"])
    env._resume_pending = True


def carried_step(last: dict | None, info: dict, episode: dict, env_ids) -> dict:
    """The ``info`` and ``episode`` entries ``[B, ...]`` a collector holds for every env
    after an output: that output's, or after a partial reset of ``env_ids`` ``[E]``
    (TorchRL keeps the other envs' entries of the step before, ``last``) its rows of
    ``env_ids`` over ``last``'s. What ``last_step`` keeps, so that a resumed run's first
    output is the one the interrupted run's next step would have read.
    """
    new = {"info": info, "episode": episode}
    if env_ids is None or last is None:
        return new
    out = {}
    for part, entries in new.items():
        out[part] = {}
        for k, v in entries.items():
            merged = last[part][k].clone()
            merged[env_ids] = v[env_ids]
            out[part][k] = merged
    return out


#: The outcome entries a reset repeats from the step that ended the env's episode: the
#: robot's (``("robot", "info")``) and each worker's own events (``("worker", "info")``).
CARRIED_INFO_KEYS = ("collision", "success", "timeout", *COLLISION_KEYS)
CARRIED_WORKER_EVENTS = tuple(k for k in (*WORKER_EVENT_KEYS, "ended") if k != "at_goal")


def carried_outcomes(env, info: dict) -> tuple[dict, dict | None]:
    """A reset's ``info`` and worker events, where the envs of ``env._carry`` (those whose
    episode ended) repeat the outcomes of the step that ended it
    (:data:`CARRIED_INFO_KEYS`, :data:`CARRIED_WORKER_EVENTS`; the others keep the
    start's, no event). A rollout's root entries of step ``t`` are then the
    ``("next", ...)`` entries of step ``t - 1``, resets included, so a logger that
    averages the root infos (TorchRL's multi-agent examples) counts each outcome once."""
    rows, last = env._carry, env._last_step
    env._carry = rows[:0]
    last_workers, workers = env._last_worker_info, None
    if last_workers is not None:  # at_goal is a state, the new episode's: False
        workers = {k: torch.zeros_like(v) for k, v in last_workers.items()}
        for k in CARRIED_WORKER_EVENTS:
            workers[k][rows] = last_workers[k][rows]
    if last is None or not rows.numel():
        return info, workers
    for k in CARRIED_INFO_KEYS:
        info[k][rows] = last["info"][k][rows].to(info[k].dtype)
    return info, workers
