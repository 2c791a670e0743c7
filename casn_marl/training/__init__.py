"""Training the robot with TorchRL: one explicit loop per learner.

:func:`train` runs a configuration (what ``casn train`` calls) into a run directory; the
loops are :func:`casn_marl.training.ppo.train`, :func:`casn_marl.training.trpo.train`,
:func:`casn_marl.training.v_learning.train` (the paper's DQN: CrowdNav's value-based deep
V-learning, ``--algo casn-dqn``) and :func:`casn_marl.training.q_learning.train`
(model-free DQN, ``--algo casn-dqn-q``). Each learner's configuration dataclass sits
beside its loop; the shared tables are :mod:`casn_marl.training.base`, reading the
trainer TOML files :mod:`casn_marl.training.loading`.
"""

from .base import ALGORITHMS, TrainConfig
from .loading import LEARNERS, load_config
from .run import train

__all__ = ["ALGORITHMS", "LEARNERS", "TrainConfig", "load_config", "train"]
