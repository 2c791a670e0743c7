"""The crowd world: its state, its rules, the torch world that applies them, and the
opt-in accelerators (the host stepper, the crowd bank).

* :mod:`casn_marl.world.state`: the state's fields, declared once
  (:class:`WorldState`, :class:`CrowdWorldState`);
* :mod:`casn_marl.world.rules`: the rules, pure functions of a state (:func:`transition`,
  :func:`robot_reward`, :func:`step_outcomes`, :func:`observe_robot`, ...);
* :mod:`casn_marl.world.world`: :class:`CrowdWorld`, B environments stepped as tensors;
* :mod:`casn_marl.world.host`: :class:`HostCrowdWorld`, one CPU env stepped on numpy views;
* :mod:`casn_marl.world.bank`: :class:`CrowdBank`, crowds simulated ahead for prefetched seeds;
* :mod:`casn_marl.world.memo`: :class:`TensorMemo`, results kept while their tensors are unchanged;
* :mod:`casn_marl.world.obstacles`: :class:`WorldObstacles`, each env's static obstacles, and
  the robot's geometry against them;
* :mod:`casn_marl.world.safety`: the robot's safe actions (:func:`safe_actions`), one step
  ahead or two, and the actions that keep out of every work zone.
"""

# state first: casn_marl.humans reads its field declarations.
from .state import CrowdWorldState, WorkerFields, WorldState  # isort: skip
from .bank import CrowdBank
from .host import HostCrowdWorld
from .memo import TensorMemo
from .obstacles import Obstacles, WorldObstacles
from .rules import (
    ROBOT_STATE_DIM,
    WORKER_OTHER_DIM,
    WORKER_OWN_COLUMNS,
    WORKER_OWN_DIM,
    CollisionSplit,
    Outcome,
    Transition,
    cap_worker_velocity,
    observe_robot,
    read_worker_own,
    robot_reward,
    step_outcomes,
    transition,
    worker_row_dim,
)
from .safety import safe_actions, safe_actions_two_steps
from .world import CrowdWorld, StepResult

# The rest of each module (the step's pieces, the bank's helpers) is imported from it.
__all__ = [
    "CrowdWorld",
    "HostCrowdWorld",
    "StepResult",
    "WorkerFields",
    "WorldState",
    "CrowdWorldState",
    "CrowdBank",
    "TensorMemo",
    "WorldObstacles",
    "Obstacles",
    "CollisionSplit",
    "transition",
    "Transition",
    "Outcome",
    "step_outcomes",
    "safe_actions",
    "safe_actions_two_steps",
    "robot_reward",
    "observe_robot",
    "cap_worker_velocity",
    "ROBOT_STATE_DIM",
    "WORKER_OWN_DIM",
    "WORKER_OTHER_DIM",
    "WORKER_OWN_COLUMNS",
    "read_worker_own",
    "worker_row_dim",
]
