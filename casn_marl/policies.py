"""Deprecated alias of :mod:`casn_marl.robot_policies` (the robot's policies), kept for
one release; the workers' policies are :mod:`casn_marl.humans.policies`."""

import sys
import warnings

from . import robot_policies
from .robot_policies import *  # noqa: F403 (the names, for readers and documentation tools)

warnings.warn(
    "casn_marl.policies is renamed casn_marl.robot_policies; the old name goes in the next release",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = robot_policies
