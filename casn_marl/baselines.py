"""The old home of :class:`~casn_marl.policies.ORCARobot`, which now lives with the other
robot policies in :mod:`casn_marl.policies`; this module re-exports it for existing imports."""

from .policies import ORCARobot

__all__ = ["ORCARobot"]
