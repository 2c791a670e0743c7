"""The human-policy interface, its registry, and the adapters for user code."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import torch

from ..world.state import WorkerFields

__all__ = [
    "CROWD_STATE_TENSORS",
    "CrowdState",
    "HumanPolicy",
    "register_human_policy",
    "make_human_policy",
    "available_human_policies",
    "preferred_velocity",
]


@dataclass(frozen=True)
class CrowdState(WorkerFields):
    """What a human policy may read: the world as of the start of a step.

    The workers' fields (:class:`~casn_marl.world.state.WorkerFields`, shared with the
    world's state), then the robot's as they see it and the crowd's settings.

    Attributes:
        position, velocity, goal: ``[B, N, 2]`` workers.
        radius, v_pref: ``[B, N]``.
        worker_type: ``[B, N]`` int64 :class:`~casn_marl.worker_types.WorkerType`.
        active: ``[B, N]`` bool; inactive slots must be ignored.
        static: ``[B, N]`` bool; the world holds these workers still whatever is returned.
        robot_position, robot_velocity: ``[B, 2]``.
        robot_radius: ``[B]``.
        robot_visible: whether humans may react to the robot (``humans_see_robot``).
        time_step: seconds.
        config: the :class:`~casn_marl.config.CrowdConfig`.
        obstacles: each env's static obstacles as RVO2 processes them
            (:class:`~casn_marl.orca_obstacles.ObstacleSet` ``[B, V, ...]``), or None: a
            world without obstacles (policies then take their own or the config
            layout's, :func:`~casn_marl.humans.policies.policy_polygons`).
        polygons: ``B`` per-env tuples of the polygons of ``obstacles`` (vertex lists),
            or None with it.
    """

    static: torch.Tensor
    robot_position: torch.Tensor
    robot_velocity: torch.Tensor
    robot_radius: torch.Tensor
    robot_visible: bool
    time_step: float
    config: Any
    obstacles: Any = None
    polygons: Any = None

    @property
    def batch_size(self) -> int:
        return self.position.shape[0]


#: The tensor fields of :class:`CrowdState`, in order (the rest are settings).
CROWD_STATE_TENSORS = tuple(
    f.name for f in fields(CrowdState) if f.type in ("torch.Tensor", torch.Tensor)
)


class HumanPolicy:
    """Base class of the scripted worker policies.

    A policy maps a :class:`CrowdState` to commanded worker velocities ``[B, N, 2]``
    for every slot in one batched call. Subclasses override :meth:`act`, and
    :meth:`reset` if they keep per-environment state.
    """

    #: The registry name.
    name: str = "custom"

    def reset(self, state: CrowdState, env_ids: torch.Tensor) -> None:
        """Called after the environments ``env_ids`` ``[E]`` were reset."""

    def act(self, state: CrowdState) -> torch.Tensor:
        """Return velocities ``[B, N, 2]``."""
        raise NotImplementedError

    def __call__(self, state: CrowdState) -> torch.Tensor:
        return self.act(state)


class _CallablePolicy(HumanPolicy):
    """Wrap a plain ``fn(state) -> [B, N, 2]``."""

    def __init__(self, fn: Callable[[CrowdState], torch.Tensor]):
        self.fn = fn
        self.name = getattr(fn, "__name__", "callable")

    def act(self, state):
        return self.fn(state)


class TensorDictHumanPolicy(HumanPolicy):
    """Run a TensorDict module as the human policy.

    The module reads ``("crowd", key)`` entries (``position``, ``velocity``, ``goal``,
    ``radius``, ``v_pref``, ``worker_type``, ``active``, ``robot_position``,
    ``robot_velocity``) of a TensorDict with batch size ``[B]`` and writes
    ``("crowd", "action")`` ``[B, N, 2]``.
    """

    def __init__(self, module):
        self.module = module
        self.name = type(module).__name__

    def act(self, state):
        from tensordict import TensorDict

        td = TensorDict(
            {"crowd": crowd_tensordict(state)},
            batch_size=[state.batch_size],
            device=state.position.device,
        )
        return self.module(td).get(("crowd", "action"))


def crowd_tensordict(state: CrowdState) -> dict[str, torch.Tensor]:
    """The tensors of a :class:`CrowdState` as a flat dict (for TensorDict modules)."""
    return {k: getattr(state, k) for k in CROWD_STATE_TENSORS}


_REGISTRY: dict[str, Callable[..., HumanPolicy]] = {}


def register_human_policy(name: str, factory: Callable[..., HumanPolicy] | None = None):
    """Register a policy factory under ``name``; usable as a decorator.

    The factory is called as ``factory(config, **kwargs)`` and returns a
    :class:`HumanPolicy` (or a callable ``state -> [B, N, 2]``).
    """

    def _register(f):
        if not isinstance(name, str) or not name:
            raise ValueError(f"human_policy: a name must be a non-empty string, got {name!r}")
        _REGISTRY[name] = f
        return f

    return _register(factory) if factory is not None else _register


def available_human_policies() -> list[str]:
    """Names accepted by ``human_policy=``."""
    return sorted(_REGISTRY)


def make_human_policy(spec, config, **kwargs) -> HumanPolicy | None:
    """Resolve ``human_policy=``: a registered name, a HumanPolicy, a callable, a
    TensorDict module, or None (every worker's action must then be given)."""
    if spec is None:
        return None
    if isinstance(spec, str):
        if spec not in _REGISTRY:
            raise ValueError(
                f"human_policy: unknown {spec!r}; registered: {available_human_policies()}"
            )
        policy = _REGISTRY[spec](config, **kwargs)
    else:
        policy = spec
    if isinstance(policy, HumanPolicy):
        return policy
    from tensordict.nn import TensorDictModuleBase  # late: `import casn_marl` skips tensordict

    if isinstance(policy, TensorDictModuleBase):
        return TensorDictHumanPolicy(policy)
    if callable(policy):
        return _CallablePolicy(policy)
    raise ValueError(f"human_policy: expected a name, a HumanPolicy or a callable, got {spec!r}")


def preferred_velocity(state: CrowdState) -> torch.Tensor:
    """Towards the goal, capped at ``v_pref`` (CrowdNav's ORCA humans): ``[B, N, 2]``."""
    to_goal = state.goal - state.position
    dist = torch.linalg.vector_norm(to_goal, dim=-1, keepdim=True)
    scale = torch.where(
        dist > state.v_pref[..., None],
        state.v_pref[..., None] / dist.clamp_min(1e-12),
        torch.ones_like(dist),
    )
    return to_goal * scale
