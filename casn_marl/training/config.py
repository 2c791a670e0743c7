"""The training configuration's public names, where they were first published.

The schema lives beside what uses it: the shared tables and the run's fields in
:mod:`casn_marl.training.base`, each learner's ``[loss]`` / ``[optim]`` tables in its
own module (:mod:`~casn_marl.training.ppo`, :mod:`~casn_marl.training.trpo`,
:mod:`~casn_marl.training.v_learning`, :mod:`~casn_marl.training.q_learning`), reading
the files in :mod:`casn_marl.training.loading`, the checks in :mod:`casn_marl.checks`.
Every name users imported from here still imports from here; the learners' classes load
their modules (torchrl) on first use.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ..checks import ConfigError
from ..seeds import (
    DEMONSTRATION_STREAM,
    MAX_RUN_SEED,
    MAX_WORKERS,
    RUN_SEED_STRIDE,
    WORKER_SEED_STRIDE,
    run_seed_base,
)
from .base import (
    ALGORITHMS,
    BACKENDS,
    CollectorConfig,
    EnvConfig,
    EvalConfig,
    ImitationConfig,
    TrainConfig,
    episode_seed_base,
    step_discount,
)
from .loading import LEARNERS, config_class, config_from_dict, load_config, parse_overrides

__all__ = [
    "ALGORITHMS",
    "LEARNERS",
    "ConfigError",
    "EnvConfig",
    "CollectorConfig",
    "BACKENDS",
    "WORKER_SEED_STRIDE",
    "RUN_SEED_STRIDE",
    "DEMONSTRATION_STREAM",
    "MAX_RUN_SEED",
    "MAX_WORKERS",
    "run_seed_base",
    "episode_seed_base",
    "step_discount",
    "ImitationConfig",
    "EvalConfig",
    "TrainConfig",
    "PPOConfig",
    "TRPOConfig",
    "ValueConfig",
    "DQNConfig",
    "config_class",
    "load_config",
    "config_from_dict",
    "parse_overrides",
]

if TYPE_CHECKING:  # what documentation tools resolve; at run time, __getattr__ below
    from .ppo import PPOConfig
    from .q_learning import DQNConfig
    from .trpo import TRPOConfig
    from .v_learning import ValueConfig

#: The learners' own tables, by the module that defines them (imported on first use).
_LEARNER_NAMES = {
    "PPOConfig": "ppo",
    "PPOLoss": "ppo",
    "PPOOptim": "ppo",
    "TRPOConfig": "trpo",
    "TRPOLoss": "trpo",
    "TRPOOptim": "trpo",
    "ValueConfig": "v_learning",
    "ValueLoss": "v_learning",
    "ValueOptim": "v_learning",
    "TIMEOUT_TARGETS": "v_learning",
    "TERMINAL_SCORES": "v_learning",
    "DQNConfig": "q_learning",
    "DQNLossConfig": "q_learning",
    "DQNOptim": "q_learning",
}


def __getattr__(name: str):
    if name in _LEARNER_NAMES:
        module = importlib.import_module(f"{__package__}.{_LEARNER_NAMES[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
