"""The training loops' shared pieces, where they were first published.

They live in modules of their own: the run directory (:mod:`~casn_marl.training.rundir`),
the env (:mod:`~casn_marl.training.envs`), the collectors, Ray included
(:mod:`~casn_marl.training.collectors`), the episode log
(:mod:`~casn_marl.training.episode_log`) and the loop's bookkeeping
(:mod:`~casn_marl.training.loop`). Every name users imported from here still imports
from here.
"""

from __future__ import annotations

from .collectors import WorkerEnv, collection_state, join_ray_cluster, make_collector
from .envs import check_crowds_fit, load_curriculum, make_env
from .episode_log import EpisodeLog
from .loop import Loop, advance_curriculum, log_scalars, make_logger
from .rundir import RunDir

__all__ = [
    "RunDir",
    "EpisodeLog",
    "make_env",
    "load_curriculum",
    "check_crowds_fit",
    "make_collector",
    "join_ray_cluster",
    "make_logger",
    "advance_curriculum",
    "start_collection",
    "collection_state",
    "WorkerEnv",
    "log_scalars",
]


def start_collection(cfg, run, env, policy, state, progress: bool):
    """``(collector, logger, log, batches)`` of a :class:`~casn_marl.training.loop.Loop`
    (the loops build a ``Loop`` now)."""
    loop = Loop(cfg, run, env, policy, state, progress)
    return loop.collector, loop.logger, loop.log, loop.batches
