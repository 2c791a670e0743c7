"""casn-marl: context-appropriate social navigation among construction workers.

A batched, tensor-native crowd world (:class:`CrowdWorld`) with CrowdNav's protocol and
the CASN paper's per-type work zones, seen through PettingZoo and TorchRL.
"""

from . import forking as _forking  # noqa: F401  (one torch thread in forked children)
from . import gym_env as _gym_env  # noqa: F401  (registers "casn_marl/CASN-v0")
from .actions import N_ACTIONS, action_table
from .config import CrowdConfig
from .geometry import separation_along_step
from .humans import (
    CrowdState,
    HumanPolicy,
    available_human_policies,
    make_human_policy,
    register_human_policy,
)
from .metrics import EPISODE_KEYS, SUMMARY_KEYS, Event, summarize
from .pettingzoo_env import CASNParallelEnv, env, parallel_env
from .scenarios import sample_crowd
from .worker_types import DEFAULT_ZONES, ZONE_NAMES, WorkerType
from .world import CrowdWorld, StepResult, Transition, WorldState, transition

__version__ = "0.1.0"

__all__ = [
    "CASNParallelEnv",
    "CrowdConfig",
    "CrowdState",
    "CrowdWorld",
    "DEFAULT_ZONES",
    "EPISODE_KEYS",
    "Event",
    "HumanPolicy",
    "N_ACTIONS",
    "SUMMARY_KEYS",
    "StepResult",
    "Transition",
    "WorkerType",
    "WorldState",
    "ZONE_NAMES",
    "action_table",
    "available_human_policies",
    "env",
    "make_human_policy",
    "parallel_env",
    "register_human_policy",
    "sample_crowd",
    "separation_along_step",
    "summarize",
    "transition",
]

# The TorchRL view and the curriculum import torchrl, which is slow: load them on first use.
_LAZY = {"CASNEnv": "torchrl", "DensityCurriculum": "curriculum"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
