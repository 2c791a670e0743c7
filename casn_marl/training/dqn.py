"""Deprecated alias of :mod:`casn_marl.training.q_learning` (model-free DQN on TorchRL's
``DQNLoss``, ``learner = "dqn"``, ``--algo dqn-q``), kept for one release."""

import sys
import warnings

from . import q_learning
from .q_learning import *  # noqa: F403 (the names, for readers and documentation tools)

warnings.warn(
    "casn_marl.training.dqn is renamed casn_marl.training.q_learning; the old name goes "
    "in the next release",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = q_learning
