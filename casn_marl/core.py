"""Deprecated: the world moved to :mod:`casn_marl.world`; this alias module goes in the next
release.

``from casn_marl.core import X`` keeps working for every name it exported, with a
:class:`DeprecationWarning` on import; import from :mod:`casn_marl.world` instead.
Renamed there: ``robot_observation`` (the function) is
:func:`~casn_marl.world.rules.observe_robot`.
"""

import warnings

from .world import (
    ROBOT_STATE_DIM,
    WORKER_OTHER_DIM,
    WORKER_OWN_COLUMNS,
    WORKER_OWN_DIM,
    CrowdWorld,
    Outcome,
    StepResult,
    Transition,
    WorldState,
    read_worker_own,
    robot_reward,
    step_outcomes,
    transition,
    worker_row_dim,
)
from .world import observe_robot as robot_observation

warnings.warn(
    "casn_marl.core is deprecated: import from casn_marl.world",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = [
    "CrowdWorld",
    "StepResult",
    "WorldState",
    "Outcome",
    "Transition",
    "transition",
    "robot_reward",
    "robot_observation",
    "step_outcomes",
    "ROBOT_STATE_DIM",
    "WORKER_OWN_COLUMNS",
    "read_worker_own",
    "worker_row_dim",
    "WORKER_OWN_DIM",
    "WORKER_OTHER_DIM",
]
