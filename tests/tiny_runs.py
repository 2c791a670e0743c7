"""Tiny configurations of every learner, shared by the training tests."""

from __future__ import annotations

import copy

import torch

from casn_marl.training.config import ALGORITHMS, config_from_dict

# One intra-op thread: on tiny batches a second one only contends (a busy 2-core machine
# then runs them tens of times slower).
torch.set_num_threads(1)

#: 4 envs of 3 straight-walking workers, 3 s episodes, 32-frame batches.
TINY_BATCH = 32

_REPLAY = {
    "batch_size": 16,
    "updates_per_frame": 2 / TINY_BATCH,
    "buffer_size": 1000,
    "eps_decay_episodes": 10,
}
_PER_LEARNER = {
    "ppo": {"optim": {"minibatch_size": 16, "epochs": 2}},
    "trpo": {"optim": {"value_epochs": 1, "value_minibatch_size": 16}},
    "value": {"optim": _REPLAY, "loss": {"target_update_episodes": 2}},
    "dqn": {"optim": _REPLAY, "loss": {"target_update_episodes": 2}},
}


def tiny_config(algo: str, **changes):
    """A tiny run of ``algo``; ``changes`` are dotted fields (``{"optim.lr": 0.1}``)."""
    learner, _ = ALGORITHMS[algo]
    world = {"time_limit": 3.0, "timeout_margin": 0.0}
    if learner == "value":  # the lookahead learner stores no timeout: let episodes succeed
        world["robot_goal"] = [0.0, -2.5]
    data = {
        "algo": algo,
        "episodes": 10_000,
        "checkpoint_every": 1,
        "env": {
            "curriculum": None,
            "n_humans": 3,
            "max_humans": 4,
            "human_policy": "linear",
            "world": world,
        },
        "collector": {"num_envs": 4, "frames_per_batch": TINY_BATCH},
        "eval": {"episodes": 0},
        **copy.deepcopy(_PER_LEARNER[learner]),
    }
    for key, value in changes.items():
        *parents, leaf = key.split(".")
        node = data
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return config_from_dict(data, "<tiny>")
