"""Training the robot with TorchRL: one explicit loop per learner.

:func:`train` runs a configuration (what ``casn train`` calls) into a run directory; the
loops are :func:`casn_marl.training.ppo.train`, :func:`casn_marl.training.trpo.train`,
:func:`casn_marl.training.value.train` (the paper's value-based DQN) and
:func:`casn_marl.training.dqn.train` (model-free DQN). Configurations are dataclasses
(:mod:`casn_marl.training.config`), read from the trainer TOML files.
"""

from .config import ALGORITHMS, LEARNERS, TrainConfig, load_config
from .run import train

__all__ = ["ALGORITHMS", "LEARNERS", "TrainConfig", "load_config", "train"]
