"""Deprecated alias of :mod:`casn_marl.training.v_learning` (the paper's DQN: CrowdNav's
value-based deep V-learning, ``learner = "value"``), kept for one release."""

import sys
import warnings

from . import v_learning
from .v_learning import *  # noqa: F403 (the names, for readers and documentation tools)

warnings.warn(
    "casn_marl.training.value is renamed casn_marl.training.v_learning; the old name goes "
    "in the next release",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = v_learning
