"""The PettingZoo view's actions: a step's dict of agent actions, validated whole and
turned into the world's batched tensors before anything changes.

Bad input (unknown agent, an agent that is done or not in ``agents``, step before reset,
NaN/inf, an out-of-range discrete action, a continuous action of the wrong shape) raises
a ``ValueError`` or ``RuntimeError`` naming the agent. Continuous actions outside their
``Box`` are not errors: the world caps them.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from .actions import N_ACTIONS

__all__ = ["ROBOT", "parse_actions"]

#: The robot's agent name.
ROBOT = "robot_0"
# Velocity commands longer than this are shortened to it before the float32 cast (their
# float32 norm would overflow); far above any v_pref, so the world's cap is unchanged.
MAX_COMMAND = 1e18


def as_number_array(agent: str, value) -> np.ndarray:
    """A numeric numpy array from an action, or a ValueError naming the agent."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{agent}: expected a numeric action, got {value!r}") from exc
    if array.dtype.kind not in "iuf":
        raise ValueError(f"{agent}: expected a numeric action, got {value!r}")
    if array.dtype.kind == "f":
        array = array.astype(np.float64)  # float128 beyond float64's range becomes inf
    if not np.isfinite(array).all():
        raise ValueError(f"{agent}: action contains NaN or inf: {value!r}")
    return array


def capped_velocity(array: np.ndarray, dtype=np.float32) -> np.ndarray:
    """A ``(2,)`` velocity in ``dtype`` (the world's), scaled (in float64, keeping its
    direction) to a length of at most :data:`MAX_COMMAND`, so that no component or norm
    overflows float32; the world then caps it at v_pref along the same direction."""
    array = array.astype(np.float64)
    norm = float(np.hypot(array[0], array[1]))
    if norm > MAX_COMMAND:
        array = array * (MAX_COMMAND / norm)
    return array.astype(dtype)


def parse_actions(env, actions):
    """Validate the whole dict, then build the world's tensors; nothing changes on error.

    Returns:
        ``robot_action`` (``[1]`` int64 or ``[1, 2]``), and ``worker_velocity
        [1, N, 2]`` with ``worker_override [1, N]``, or None, None when no worker acts.
    """
    if bool(env.world.needs_reset[0]):
        raise RuntimeError("step() before reset(): call reset() first")
    if not isinstance(actions, Mapping):
        raise ValueError(
            f"actions: expected a dict of agent name -> action, got {type(actions).__name__}"
        )
    unknown = [a for a in actions if a not in env.observation_spaces]
    if unknown:
        raise ValueError(f"unknown agent(s) {unknown}; possible agents: {env._possible_str()}")
    if env.pad_agents:
        actions = {a: v for a, v in actions.items() if a not in env._absent}
    stale = [a for a in actions if a not in env._live]
    if stale:
        raise ValueError(
            f"action(s) for agent(s) {stale} not in agents: done, or absent "
            f"from this episode (agents: {env.agents})"
        )
    if not env.agents:
        raise RuntimeError("the episode is over: call reset() before step()")
    # A live worker's None defers to the human policy (the AEC view passes one per turn).
    actions = {a: v for a, v in actions.items() if v is not None or a == ROBOT}
    if ROBOT not in actions:
        raise ValueError(f"{ROBOT}: missing action; the robot acts on every step")
    robot_action = checked_robot_action(env.config, actions[ROBOT], env._float)
    acting = [a for a in env.agents[1:] if a in actions]
    if env.world.human_policy is None and len(acting) < len(env.agents) - 1:
        missing = [a for a in env.agents[1:] if a not in actions]
        raise ValueError(f"human_policy=None: every live worker needs an action; missing {missing}")
    if not acting:
        return robot_action, None, None
    values = np.stack([checked_worker_action(a, actions[a], env._float) for a in acting])
    slots = [env._slot[a] for a in acting]
    n = env.config.max_humans
    worker_velocity = torch.zeros(1, n, 2, dtype=env.world.dtype)
    override = torch.zeros(1, n, dtype=torch.bool)
    worker_velocity[0, slots] = torch.from_numpy(values).to(env.world.dtype)
    override[0, slots] = True
    return robot_action, worker_velocity, override


def checked_robot_action(config, value, float_type) -> torch.Tensor:
    """The robot's ``value`` as ``[1]`` int64 or ``[1, 2]`` of ``float_type``."""
    if type(value) is int and config.robot_action == "discrete":
        return action_index(value)  # a plain int, the common case: no array
    array = as_number_array(ROBOT, value)
    if config.robot_action == "continuous":
        if array.shape != (2,):
            raise ValueError(
                f"{ROBOT}: expected a continuous action of shape (2,), got shape {array.shape}"
            )
        if config.kinematics == "holonomic":
            return torch.from_numpy(capped_velocity(array, float_type))[None]
        # (speed, rotation): the world clamps each component; clip first to float32 range.
        clipped = np.clip(array.astype(np.float64), -MAX_COMMAND, MAX_COMMAND)
        return torch.from_numpy(clipped.astype(float_type))[None]
    if array.size != 1 or array.ndim > 1:
        raise ValueError(f"{ROBOT}: expected one action index, got shape {array.shape}")
    index = array.reshape(()).item()
    if index != int(index):
        raise ValueError(f"{ROBOT}: discrete action {index!r} is not an integer")
    return action_index(index)


def action_index(index) -> torch.Tensor:
    """``[1]`` int64 of a whole-number ``index``, or a ValueError if out of range."""
    if not 0 <= index < N_ACTIONS:
        raise ValueError(f"{ROBOT}: discrete action {index!r} out of range [0, {N_ACTIONS})")
    return torch.tensor([int(index)], dtype=torch.int64)


def checked_worker_action(agent: str, value, float_type) -> np.ndarray:
    """A worker's velocity ``value`` as ``(2,)`` of ``float_type``."""
    array = as_number_array(agent, value)
    if array.shape != (2,):
        raise ValueError(f"{agent}: expected a velocity of shape (2,), got shape {array.shape}")
    return capped_velocity(array, float_type)
