"""One training run: a new run directory, or a resumed one, handed to its learner's loop.

A run directory holds ``config.json`` (the configuration, for people), ``episodes.csv``
(every finished training episode), TorchRL's CSV logs under ``logs/``,
``checkpoint.pt`` (the latest resumable state, configuration included; see
:mod:`casn_marl.checkpoint`) and ``policy.pt`` (the final greedy policy).
"""

from __future__ import annotations

from pathlib import Path

from .base import TrainConfig
from .loading import learner_module
from .rundir import RunDir

__all__ = ["train"]


def train(
    cfg: TrainConfig | None,
    out: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    episodes: int | None = None,
    frames: int | None = None,
    evaluate: bool | None = None,
    ray_address: str | None = None,
):
    """Train ``cfg`` into the new directory ``out``, or continue the run in ``out``.

    Args:
        cfg: the configuration (ignored on resume: the checkpoint's is used).
        out: the run directory; a new run refuses one that already holds files.
        resume: continue from ``out/checkpoint.pt``.
        progress: draw the episode progress bar.
        episodes, frames: on resume, a new (larger) budget.
        ray_address: on resume, the Ray cluster to join (a checkpoint never chooses one:
            :func:`~casn_marl.training.collectors.resume_cluster`).
        evaluate: whether the caller will test the policy at ``eval.n_humans`` workers
            afterwards, as ``casn train`` does (None: when ``eval.episodes > 0``). Those
            counts must fit the run's world too, and are checked before training.

    Returns:
        The learner's :class:`~casn_marl.training.result.TrainResult`.

    Raises:
        ValueError: ``out`` already holds a run (without ``resume``), or a bad budget.
        CheckpointError: a missing or unreadable checkpoint (with ``resume``).
    """
    state = None
    from .collectors import join_ray_cluster, resume_cluster
    from .envs import check_crowds_fit, make_env

    def eval_counts(cfg):
        tested = cfg.eval.episodes > 0 if evaluate is None else evaluate
        return cfg.eval.n_humans if tested else ()

    if resume:
        run, cfg, state = RunDir.open(out)
        resume_cluster(cfg, ray_address)
        if episodes is not None:
            cfg.episodes = episodes
        if frames is not None:
            cfg.frames = frames
        cfg.check()
        counts = eval_counts(cfg)
        if counts:  # its stages were checked when it began; this evaluation may be new
            check_crowds_fit(make_env(cfg, num_envs=1), stages=False, eval_counts=counts)
        join_ray_cluster(cfg)
    else:
        if cfg is None:
            raise ValueError("train: give a configuration, or resume=True")
        # Build one env first: a bad env field or curriculum, or a density the scenario
        # cannot hold, fails before any file exists; so does a Ray cluster that does not
        # answer.
        check_crowds_fit(make_env(cfg, num_envs=1), eval_counts=eval_counts(cfg))
        join_ray_cluster(cfg)
        run = RunDir.create(out, cfg)
    return learner_module(cfg.learner).train(cfg, run, state, progress)
