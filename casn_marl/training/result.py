"""What a training loop returns, and the end every loop shares: ``policy.pt``."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from ..robot_policies import save_policy
from .base import TrainConfig
from .episode_log import EpisodeLog
from .rundir import RunDir

__all__ = ["TrainResult", "finish"]


@dataclass
class TrainResult:
    """A finished (or paused) training run.

    Attributes:
        cfg: its configuration.
        run: its directory.
        env: the trainer's env, as the last batch left it (with ``--collector multi`` or
            ``ray`` the workers collect in envs of their own; this one holds the
            curriculum the trainer decided).
        actor: the trained module that ``policy.pt`` holds (a categorical or Q actor, or
            the value network of the lookahead learner).
        episodes, frames: training episodes finished and frames collected, in all.
        summary: :func:`~casn_marl.metrics.summarize` of the last finished episodes.
        wall_s: wall time of this call (imitation included).
        parts: the learner's other pieces (critic, loss, replay buffer...), for tests.
    """

    cfg: TrainConfig
    run: RunDir
    env: object
    actor: object
    episodes: int
    frames: int
    summary: dict | None
    wall_s: float
    parts: dict = field(default_factory=dict)


def finish(cfg: TrainConfig, run: RunDir, env, actor, log: EpisodeLog, t0: float, **parts):
    """Write ``policy.pt`` (the greedy policy) and return the :class:`TrainResult`."""
    save_policy(run.path / "policy.pt", cfg, env, actor, critic=parts.get("critic"))
    return TrainResult(
        cfg, run, env, actor, log.episodes, log.frames, log.summary(), time.time() - t0, parts
    )
