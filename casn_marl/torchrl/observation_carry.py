"""The robot's observation carried across a partial reset of :class:`~casn_marl.torchrl.CASNEnv`.

At ``B = 1,024`` some env ends at nearly every step, so TorchRL's ``step_and_maybe_reset``
asks for the observation twice a step: after the step, then after the reset of the envs
that ended. Each env's observation reads only its own state (and with
``robot_action_mask_prediction="policy"`` its own crowd's commands, which the world keeps
across the reset the same way), so after the reset only the reset envs' rows are new: the
others are the step's, kept. Speed only: ``tests/views/test_observation_carry.py`` pins the
carried observation to the one computed afresh, bit for bit.

The kept observation stands only while the world is exactly as the output that computed
it left it: the same state tensors (by identity and version), obstacles, config and human
policy, and the kept tensors themselves unedited. Anything else computes it afresh.
"""

from __future__ import annotations

import torch

from ..world.memo import TensorMemo
from ..world.state import STATE_FIELDS

__all__ = ["keep_observation", "kept_observation", "observation_after_reset"]


def _inputs(world, observation: dict) -> list[torch.Tensor]:
    tensors = [getattr(world, k) for k in STATE_FIELDS] + list(observation.values())
    return tensors + ([] if world.obstacles is None else [world.obstacles.index])


def _others(world) -> tuple:
    return world.config, world.human_policy, world.obstacles, world.zones


def keep_observation(world, observation: dict) -> tuple:
    """What :func:`kept_observation` checks later: ``observation`` (``{key: [B, ...]}``,
    the world's now) in a :class:`~casn_marl.world.memo.TensorMemo` keyed on the world it
    was computed from and on its own tensors."""
    memo = TensorMemo()
    memo.put(_inputs(world, observation), observation, _others(world))
    return observation, memo


def kept_observation(world, kept: tuple | None, env_ids: torch.Tensor) -> dict | None:
    """The kept observation if the world is still as it was and the reset of ``env_ids
    [E]`` leaves some env out, else None."""
    if kept is None or env_ids.numel() == world.batch_size:
        return None
    observation, memo = kept
    return memo.peek(_inputs(world, observation), _others(world))


def observation_after_reset(world, kept: dict | None, env_ids: torch.Tensor) -> dict:
    """The robot's observation ``{key: [B, ...]}`` after the reset of ``env_ids [E]``:
    computed for those envs (:meth:`~casn_marl.world.CrowdWorld.robot_observation` of
    ``env_ids``), the others' rows ``kept`` (the observation before the reset, or None to
    compute every row: after a step, too). New tensors: nothing kept is edited."""
    if kept is None:
        return world.robot_observation()
    fresh = world.robot_observation(env_ids=env_ids)
    return {k: v.index_put((env_ids,), fresh[k]) for k, v in kept.items()}
