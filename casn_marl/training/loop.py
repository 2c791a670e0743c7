"""What every learner's loop does around its update: collect, log, checkpoint, stop.

Each learner's ``train(cfg, run, state, progress)`` reads top to bottom:

```python
env = make_env(cfg)                                  # CASNEnv, curriculum included
...                                                  # networks, loss, optimiser
loop = Loop(cfg, run, env, policy, state, progress)  # collector, logger, episode log
for batch in loop.collector:
    scalars = loop.start_batch(batch)                # episode log, curriculum
    ...                                              # the learner's update
    if loop.end_batch(scalars, learner_state):       # weights, log, checkpoint, stop
        break
return loop.finish(actor, t0, ...)                   # policy.pt, TrainResult
```
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..checkpoint import rng_state, set_rng_state
from .base import TrainConfig
from .collectors import collection_state, make_collector
from .episode_log import EpisodeLog
from .result import TrainResult, finish
from .rundir import RunDir

__all__ = ["Loop", "advance_curriculum", "check_logger", "make_logger", "log_scalars"]


class Loop:
    """A run's collector, logger and episode log, and the batch bookkeeping of its loop.

    On resume (``state``, a checkpoint) the workers' envs continue from the checkpoint's
    ``"collector"`` entry (:func:`~casn_marl.training.collectors.collection_state`), and
    the RNG states are restored last, after everything that is built here, so the next
    batch draws what the interrupted run's would.

    Args:
        cfg: the run's configuration.
        run: its directory.
        env: the trainer's env (the single collector's, or the one whose curriculum
            decides for every worker).
        policy: what the collector runs.
        state: the checkpoint being resumed, or None.
        progress: draw the episode progress bar.

    Attributes:
        collector, logger, log: TorchRL's collector and logger, the
            :class:`~casn_marl.training.episode_log.EpisodeLog`.
        batches: collected batches, over every resumed part of the run.
    """

    def __init__(self, cfg: TrainConfig, run: RunDir, env, policy, state, progress: bool):
        self.cfg, self.run, self.env = cfg, run, env
        saved = {} if state is None else state.get("collector", {})
        self.collector = make_collector(cfg, env, policy, saved.get("workers"), saved.get("rngs"))
        self.logger = make_logger(cfg, run.path)
        self.log = EpisodeLog(
            run, total=cfg.episodes, progress=progress, state=state and state["log"]
        )
        self.batches = 0 if state is None else int(state["batches"])
        if state is not None:
            set_rng_state(state["rng"])

    def start_batch(self, batch) -> dict[str, float]:
        """Count the batch, log its finished episodes, feed it to the curriculum.

        Returns:
            The curriculum's scalars (empty without one), for :meth:`end_batch`.
        """
        self.batches += 1
        self.log.add(batch)
        return advance_curriculum(self.env, self.collector, batch)

    def end_batch(self, scalars: dict, learner_state: Callable[[], dict]) -> bool:
        """Send the policy's weights to the collector, log ``scalars`` and the rolling
        episode summary, checkpoint every ``checkpoint_every`` batches and at the end.

        Args:
            scalars: the batch's scalars so far (losses, the curriculum's).
            learner_state: the learner's part of the checkpoint (its modules', optimiser's
                and buffers' states), called only when one is written.

        Returns:
            Whether the run's budget is spent (the loop stops).
        """
        cfg = self.cfg
        self.collector.update_policy_weights_()
        scalars.update(self.log.scalars())
        log_scalars(self.logger, scalars, step=self.log.frames)
        stop = self.log.done(cfg)
        if stop or self.batches % cfg.checkpoint_every == 0:
            state = learner_state()
            state.update(
                env=self.env.state_dict(),
                collector=collection_state(self.collector),
                log=self.log.state_dict(),
                batches=self.batches,
                rng=rng_state(),
            )
            self.run.save(cfg, state)
        return stop

    def finish(self, actor, t0: float, **parts) -> TrainResult:
        """Stop the collector, close the log, write ``policy.pt`` (``actor``'s greedy
        policy) and return the :class:`~casn_marl.training.result.TrainResult` (its
        ``wall_s`` counted from ``t0``, a ``time.time()``)."""
        self.collector.shutdown()
        self.log.close()
        return finish(self.cfg, self.run, self.env, actor, self.log, t0, **parts)


def advance_curriculum(env, collector, batch) -> dict[str, float]:
    """Feed the batch to the env's curriculum; tell the collector's env(s) a promotion.

    ``env`` is the trainer's env: the collecting one for the single collector, else the
    one whose curriculum decides for every worker (:meth:`~casn_marl.curriculum.
    DensityCurriculum.sync` reaches the workers' envs through ``map_fn``).

    Returns the curriculum's scalars for the logger (empty without a curriculum).
    """
    curriculum = env.curriculum
    if curriculum is None:
        return {}
    if curriculum.update(batch):
        curriculum.sync(collector)
    return curriculum.log_dict()


def check_logger(cfg: TrainConfig) -> None:
    """Raise ``ValueError`` when ``cfg.logger`` needs a package that is not installed
    (checked before a run directory is made, so a failure leaves none)."""
    if cfg.logger == "csv":
        return
    module = {"tensorboard": "tensorboard", "wandb": "wandb"}[cfg.logger]
    try:
        __import__(module)
    except ImportError:
        raise ValueError(
            f"logger: {cfg.logger!r} needs the {module!r} package (pip install {module})"
        ) from None


def make_logger(cfg: TrainConfig, out: Path):
    """TorchRL's CSVLogger by default; tensorboard or wandb when asked and installed."""
    from torchrl.record.loggers import CSVLogger

    if cfg.logger == "csv":
        return CSVLogger(exp_name="logs", log_dir=str(out))
    check_logger(cfg)
    if cfg.logger == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name="logs", log_dir=str(out))
    from torchrl.record.loggers import WandbLogger

    return WandbLogger(exp_name=out.name, save_dir=str(out))


def log_scalars(logger, scalars: dict, step: int) -> None:
    """Every finite float of ``scalars`` to the logger at ``step`` (frames)."""
    for k, v in scalars.items():
        if v is not None:
            logger.log_scalar(k, float(v), step=step)
