"""Input checks of :class:`~casn_marl.torchrl.CASNEnv`: its constructor arguments, each
step's actions, each reset's masks and seeds, and the seeds, env ids and crowds of its
explicit resets.

Every check runs before anything changes and raises a ``ValueError`` whose message starts
with the name of the argument or the TensorDict key at fault (``("robot", "action"): env
3: ...``), with the env index and the value where there is one. The step's checks cost one
reduction per key; ``CASNEnv(validate_inputs=False)`` skips them (only a missing key is
still reported, see :func:`required`).
"""

from __future__ import annotations

import numbers
from os import PathLike

import numpy as np
import torch
from tensordict import TensorDictBase

from ..actions import N_ACTIONS
from ..checks import check_device
from ..config import LIMITS, CrowdConfig
from ..curriculum import DensityCurriculum

# Velocity rows whose largest component exceeds this are scaled down to it (keeping their
# direction) before the world's float32 speed cap, whose norm would overflow; far above
# any v_pref, so the cap itself is unchanged.
MAX_COMMAND = 1e18
#: The integer dtypes accepted for indices and seeds.
INT_DTYPES = (torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8)


# -- values ---------------------------------------------------------------------------------
def check_int(name: str, value, low: int = -(2**63), high: int = 2**63) -> int:
    """A Python or numpy int (not a bool) in ``[low, high)``, or a ValueError naming it."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}: expected an int, got {value!r}")
    if not low <= int(value) < high:
        where = f">= {low}" if high == 2**63 and low != -(2**63) else f"in [{low}, {high})"
        where = where.replace("-9223372036854775808", "-2**63").replace(
            "9223372036854775808", "2**63"
        )
        raise ValueError(f"{name}: expected an int {where}, got {value!r}")
    return int(value)


def check_flag(name: str, value) -> bool:
    """A Python or numpy bool, or a ValueError naming it."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name}: expected True or False, got {value!r}")
    return bool(value)


def int_tensor(name: str, value, device) -> torch.Tensor:
    """``value`` (a tensor, array, list or int) as a flat int64 tensor, refusing bools,
    floats and ints outside int64 with a ValueError naming ``name``."""
    if isinstance(value, torch.Tensor):
        if value.dtype not in INT_DTYPES:
            raise ValueError(f"{name}: expected integers, got a {value.dtype} tensor")
        if value.device.type == "meta":
            raise ValueError(f"{name}: a tensor on the meta device holds no values")
        return value.to(device, torch.int64).reshape(-1)
    try:
        array = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name}: expected integers, got {value!r}") from exc
    if array.dtype.kind == "O" and all(
        isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in array.reshape(-1)
    ):
        raise ValueError(f"{name}: {value!r} does not fit in int64")
    if array.dtype.kind not in "iu" or (
        array.dtype.kind == "u" and array.size and int(array.max()) >= 2**63
    ):
        raise ValueError(f"{name}: expected integers in int64, got {value!r}")
    return torch.as_tensor(array.astype(np.int64), device=device).reshape(-1)


def first_bad(key, bad: torch.Tensor, value: torch.Tensor, what: str):
    """Raise a ValueError naming ``key``, the first env where ``bad`` ``[B]`` holds and the
    value there."""
    i = int(bad.nonzero()[0])
    raise ValueError(f"{key}: env {i}: {what}, got {value[i].tolist()}")


def describe(value) -> str:
    """A value for an error message: a tensor's dtype, shape and device, else its repr."""
    if isinstance(value, torch.Tensor):
        return f"{value.dtype} {list(value.shape)} on {value.device}"
    return repr(value)


# -- constructor ----------------------------------------------------------------------------
def check_arguments(
    num_envs, device, seed, workers_as_agents, curriculum, dtype, validate_inputs, info_dtype
):
    """The constructor's own arguments (CrowdConfig checks the rest); returns
    ``num_envs`` as an int and ``device`` as a ``torch.device``."""
    num_envs = check_int("num_envs", num_envs, low=1)
    if num_envs > LIMITS["envs"]:
        raise ValueError(f"num_envs: expected at most {LIMITS['envs']} envs, got {num_envs}")
    device = check_device("device", device)
    if seed is not None:
        check_int("seed", seed)
    check_flag("workers_as_agents", workers_as_agents)
    check_flag("validate_inputs", validate_inputs)
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype!r}")
    if curriculum is not None and not isinstance(curriculum, DensityCurriculum | str | PathLike):
        raise ValueError(
            f"curriculum: expected a DensityCurriculum or a TOML path, got {curriculum!r}"
        )
    if info_dtype is not None and info_dtype not in (torch.float32, torch.float64):
        raise ValueError(
            f"info_dtype: expected None, torch.float32 or torch.float64, got {info_dtype!r}"
        )
    return num_envs, device


def scripted_robot(spec, config: CrowdConfig, workers_as_agents: bool):
    """``(robot policy or None, config)`` from ``robot_policy`` (see
    :class:`~casn_marl.torchrl.CASNEnv`); the ORCA robot switches a discrete robot to
    continuous velocities."""
    if spec is None:
        return None, config
    if not workers_as_agents:
        raise ValueError(
            "robot_policy: a scripted robot needs workers_as_agents=True (otherwise "
            "nobody would act); leave it None to learn the robot"
        )
    if isinstance(spec, str):
        if spec == "orca":
            from ..robot_policies import ORCARobot

            if config.kinematics != "holonomic":
                raise ValueError(
                    "robot_policy: 'orca' commands holonomic velocities; "
                    f"kinematics={config.kinematics!r} needs a callable"
                )
            return ORCARobot(), config.replace(robot_action="continuous")
        if spec == "static":
            discrete = config.robot_action == "discrete"
            # Discrete row 0 is the stop action.
            return (lambda world: world.robot_velocity.new_zeros(
                (world.batch_size,) if discrete else (world.batch_size, 2),
                dtype=torch.int64 if discrete else world.dtype,
            )), config  # fmt: skip
        raise ValueError(
            f"robot_policy: unknown {spec!r}; choose 'orca', 'static', a callable or None"
        )
    if not callable(spec):
        raise ValueError(
            f"robot_policy: expected 'orca', 'static', a callable or None, got {spec!r}"
        )
    return spec, config


# -- resets ---------------------------------------------------------------------------------
def check_reset_input(env, tensordict: TensorDictBase) -> None:
    """``"_reset"`` masks and ``"episode_seed"`` of a reset of ``env``, before anything
    changes."""
    for key in env.reset_keys:
        value = tensordict.get(key, None)
        if value is None:
            continue
        done_key = "done" if isinstance(key, str) else (*key[:-1], "done")
        shape = env.full_done_spec[done_key].shape
        if (
            not isinstance(value, torch.Tensor)
            or value.dtype != torch.bool
            or value.shape != shape
            or value.device != env.device
        ):
            raise ValueError(
                f"{key}: expected a torch.bool mask of shape {list(shape)} on "
                f"{env.device}, got {describe(value)}"
            )
    seeds = tensordict.get("episode_seed", None)
    if seeds is not None:
        b = env.num_envs
        if (
            not isinstance(seeds, torch.Tensor)
            or seeds.dtype not in INT_DTYPES
            or seeds.shape not in ((b,), (b, 1))
            or seeds.device != env.device
        ):
            raise ValueError(
                f"episode_seed: expected integer seeds of shape [{b}] on {env.device}, "
                f"got {describe(seeds)}"
            )


def checked_env_ids(env_ids: torch.Tensor, b: int) -> None:
    """Refuse ``env_ids`` ``[E]`` outside ``[0, b)`` or repeated."""
    if env_ids.numel() and (int(env_ids.min()) < 0 or int(env_ids.max()) >= b):
        bad = ((env_ids < 0) | (env_ids >= b)).nonzero()[0]
        raise ValueError(f"env_ids: expected indices in [0, {b}), got {int(env_ids[bad])}")
    if env_ids.unique().numel() != env_ids.numel():
        raise ValueError(f"env_ids: each env may be reset once, got {env_ids.tolist()}")


# -- steps ----------------------------------------------------------------------------------
def checked_actions(env, tensordict: TensorDictBase):
    """The step's robot action (``[B]`` or ``[B, 2]``; the scripted robot's with
    ``robot_policy``) and worker velocities (``[B, N, 2]`` or None), checked before
    anything changes (one reduction per key), with huge finite velocities shortened
    (see :data:`MAX_COMMAND`)."""
    b, cfg = env.num_envs, env.config
    if env.robot_policy is not None:
        action = scripted_robot_action(env)
    else:
        action = checked_robot_action(env, tensordict)
    if not env.workers_as_agents:
        return action, None
    key = (env.worker_group, "action")
    velocity = checked_tensor(env, tensordict, key)
    expected = (b, cfg.max_humans, 2)
    if velocity.shape != expected:
        raise ValueError(f"{key}: expected shape {list(expected)}, got {list(velocity.shape)}")
    return action, finite_velocity(key, velocity, keep_direction=True)


def checked_robot_action(env, tensordict: TensorDictBase) -> torch.Tensor:
    """The step's ``("robot", "action")`` as ``[B]`` indices or ``[B, 2]``, checked."""
    b, cfg = env.num_envs, env.config
    key = ("robot", "action")
    action = checked_tensor(env, tensordict, key)
    if cfg.robot_action == "discrete":
        if action.dtype not in INT_DTYPES:
            raise ValueError(
                f"{key}: expected integer indices in [0, {N_ACTIONS}), got dtype {action.dtype}"
            )
        if action.shape[:1] != (b,) or action.numel() != b:
            raise ValueError(f"{key}: expected shape [{b}, 1], got {list(action.shape)}")
        action = action.reshape(b)
        lo, hi = torch.aminmax(action)
        if bool((lo < 0) | (hi >= N_ACTIONS)):
            bad = (action < 0) | (action >= N_ACTIONS)
            first_bad(key, bad, action, f"expected an index in [0, {N_ACTIONS})")
    else:
        if action.shape[:1] != (b,) or action.numel() != 2 * b or action.shape[-1] != 2:
            raise ValueError(f"{key}: expected shape [{b}, 1, 2], got {list(action.shape)}")
        action = finite_velocity(
            key, action.reshape(b, 2), keep_direction=cfg.kinematics == "holonomic"
        )
    return action


def checked_tensor(env, tensordict: TensorDictBase, key) -> torch.Tensor:
    """``tensordict[key]``: present, a tensor on ``env``'s device, of a real dtype."""
    value = tensordict.get(key, None)
    if value is None:
        raise ValueError(missing_message(env, key))
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"{key}: expected a tensor, got {type(value).__name__}")
    if value.device != env.device:
        raise ValueError(f"{key}: expected a tensor on {env.device}, got {value.device}")
    if value.dtype == torch.bool or value.is_complex():
        raise ValueError(f"{key}: expected a real number dtype, got {value.dtype}")
    return value


def finite_velocity(key, v: torch.Tensor, keep_direction: bool) -> torch.Tensor:
    """``v`` ``[B, ..., 2]``, refused where NaN or inf; rows with a component beyond
    :data:`MAX_COMMAND` are shortened to it (along their direction when
    ``keep_direction``, else component-wise)."""
    if not v.is_floating_point() or v.numel() == 0:
        return v
    m = v.abs().amax().double()  # MAX_COMMAND is inf in float16
    if bool(m <= MAX_COMMAND):  # False for NaN and inf too
        return v
    b = v.shape[0]
    bad = ~torch.isfinite(v).reshape(b, -1).all(1)
    if bool(bad.any()):
        first_bad(key, bad, v, "expected finite values")
    if not keep_direction:
        return v.clamp(-MAX_COMMAND, MAX_COMMAND)
    top = v.abs().amax(-1, keepdim=True)
    return torch.where(top > MAX_COMMAND, v * (MAX_COMMAND / top), v)


def scripted_robot_action(env) -> torch.Tensor:
    """The scripted robot's action of this step: ``[B]`` indices or ``[B, 2]``."""
    b = env.num_envs
    action = env.robot_policy(env.world)
    discrete = env.config.robot_action == "discrete"
    shape = (b,) if discrete else (b, 2)
    if not isinstance(action, torch.Tensor) or action.shape != shape:
        raise ValueError(
            f"robot_policy: expected a tensor of shape {list(shape)}, got {describe(action)}"
        )
    return action.to(env.device)


def required(env, tensordict: TensorDictBase, key) -> torch.Tensor:
    """``tensordict[key]``, or a ValueError naming the missing key (unchecked steps)."""
    value = tensordict.get(key, None)
    if value is None:
        raise ValueError(missing_message(env, key))
    return value


def missing_message(env, key) -> str:
    """The error of a step whose input lacks ``key``."""
    hint = ""
    if key == ("robot", "action") and env.workers_as_agents:
        hint = (
            "; for worker-only learning give the env a scripted robot "
            "(robot_policy='orca', 'static' or a callable)"
        )
    return f"{key}: missing from the step's input; every step needs it{hint}"


def check_crowds(config: CrowdConfig, crowds, expected: int) -> None:
    """Refuse ``crowds`` that :func:`~casn_marl.scenarios.given_crowds` refuses (naming the
    crowd's index and field) or that are not ``expected`` crowds, one per env."""
    from ..scenarios import crowd_sizes, given_crowds

    if len(crowd_sizes(crowds)) != expected:  # counted before any crowd is read
        raise ValueError(f"crowds: expected {expected} crowds (one per env), got {len(crowds)}")
    given_crowds(config, crowds, torch.zeros(len(crowds), dtype=torch.int64))


def render_arguments(mode, env_index, agent_index_focus, num_envs: int) -> int:
    """``CASNEnv.render``'s arguments, checked (VMAS's keywords, with the one drawing this
    env makes): the env index."""
    if mode != "rgb_array":
        raise ValueError(f"mode: only 'rgb_array' is drawn, got {mode!r}")
    env_index = check_int("env_index", env_index, low=0, high=num_envs)
    if agent_index_focus is not None:
        raise ValueError(
            f"agent_index_focus: only None (the whole scene) is drawn, got {agent_index_focus!r}"
        )
    return env_index


def group_name(name) -> str:
    """The workers' group name, checked: a non-empty string other than the env's own
    groups and keys."""
    taken = ("robot", "curriculum", "done", "terminated", "truncated", "next")
    if not isinstance(name, str) or not name or name in taken:
        raise ValueError(f"worker_group: expected a non-empty name not in {taken}, got {name!r}")
    return name
