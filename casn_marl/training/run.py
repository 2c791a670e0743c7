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
        cfg: the configuration (ignored on resume: the checkpoint's is used, or a run's
            ``config.json`` when it stopped before its first checkpoint: it starts again).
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
        ValueError: ``out`` already holds a run (without ``resume``), a bad budget, or
            (with ``resume``) a run that already spent its budget.
        CheckpointError: a missing or unreadable checkpoint (with ``resume``).
    """
    state = None
    from .collectors import join_ray_cluster, resume_cluster
    from .envs import check_crowds_fit, make_env
    from .loop import check_logger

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
        if state is not None:
            _check_not_finished(run, cfg, state)
    elif cfg is None:
        raise ValueError("train: give a configuration, or resume=True")
    if state is not None:
        check_logger(cfg)
        counts = eval_counts(cfg)
        if counts:  # its stages were checked when it began; this evaluation may be new
            check_crowds_fit(make_env(cfg, num_envs=1), stages=False, eval_counts=counts)
        join_ray_cluster(cfg)
    else:
        # Build one env first: a bad env field or curriculum, or a density the scenario
        # cannot hold, fails before any file exists; so do a logger whose package is
        # missing and a Ray cluster that does not answer.
        check_crowds_fit(make_env(cfg, num_envs=1), eval_counts=eval_counts(cfg))
        check_logger(cfg)
        join_ray_cluster(cfg)
        if not resume:
            run = RunDir.create(out, cfg)
    return learner_module(cfg.learner).train(cfg, run, state, progress)


def _check_not_finished(run: RunDir, cfg: TrainConfig, state: dict) -> None:
    """Refuse to resume a run whose checkpoint already spent the (new) budget: it would
    train one more batch and replace its ``policy.pt``."""
    log = state.get("log") if isinstance(state, dict) else None
    done = isinstance(log, dict) and (
        _count(log, "episodes") >= cfg.episodes
        or (cfg.frames is not None and _count(log, "frames") >= cfg.frames)
    )
    if done:
        spent = f"{_count(log, 'episodes')} episodes, {_count(log, 'frames')} frames"
        raise ValueError(
            f"--resume: the run in {run.path} already finished ({spent}); give a larger "
            "--episodes or --frames to train it further"
        )


def _count(log: dict, key: str) -> int:
    """A checkpoint log's count, or -1 when it is no count (the episode log names it)."""
    value = log.get(key)
    return int(value) if isinstance(value, int) and not isinstance(value, bool) else -1
