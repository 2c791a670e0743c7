"""Training the robot with TorchRL: run configuration, learners, checkpoints.

:func:`~casn_marl.training.run.train` runs one :class:`~casn_marl.training.config.RunConfig`
(what ``casn train`` calls); the learners are in :mod:`~casn_marl.training.dqn`,
:mod:`~casn_marl.training.trpo`, :mod:`~casn_marl.training.ppo` and
:mod:`~casn_marl.training.sarl`.
"""

from .config import ALGORITHMS, RunConfig

__all__ = ["ALGORITHMS", "RunConfig", "train"]


def train(*args, **kwargs):
    """See :func:`casn_marl.training.run.train`."""
    from .run import train as _train

    return _train(*args, **kwargs)
