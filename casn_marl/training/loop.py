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

A run that diverges stops: :meth:`Loop.end_batch` raises :class:`TrainingDiverged` at
the first batch whose scalars (losses) are not finite, whose update left a NaN or inf in
the policy's weights, or whose checkpoint would hold one, before it sends those weights
or writes anything of the batch; the last finite checkpoint stays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import torch

from ..checkpoint import rng_state, set_rng_state
from .base import TrainConfig
from .collectors import collection_state, make_collector
from .episode_log import EpisodeLog
from .result import TrainResult, finish
from .rundir import RunDir

__all__ = [
    "Loop",
    "TrainingDiverged",
    "advance_curriculum",
    "check_logger",
    "make_logger",
    "log_scalars",
]

#: Checkpoint entries that hold collected data, not weights (the replay buffers): the
#: divergence check does not scan them.
_DATA_ENTRIES = ("replay", "memory")


class TrainingDiverged(ValueError):
    """A loss or a weight of the run turned NaN or inf; the run stopped before writing
    that batch's checkpoint or ``policy.pt`` (``casn train`` exits 2)."""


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
        saved: the batch of the last checkpoint written (or resumed from); None before
            the first.
    """

    def __init__(self, cfg: TrainConfig, run: RunDir, env, policy, state, progress: bool):
        self.cfg, self.run, self.env, self.policy = cfg, run, env, policy
        saved = {} if state is None else state.get("collector", {})
        self.collector = make_collector(cfg, env, policy, saved.get("workers"), saved.get("rngs"))
        self.logger = make_logger(cfg, run.path)
        self.log = EpisodeLog(
            run, total=cfg.episodes, progress=progress, state=state and state["log"]
        )
        self.batches = 0 if state is None else int(state["batches"])
        self.saved = None if state is None else self.batches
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

        Raises:
            TrainingDiverged: a scalar is not finite, or a weight of the policy or of
                the checkpoint due is NaN or inf; the collector is shut down and nothing
                of the batch is saved.
        """
        cfg = self.cfg
        bad = next((k for k, v in scalars.items() if v is not None and not math.isfinite(v)), None)
        if bad is not None:
            self._diverged(f"{bad} is {scalars[bad]}")
        # The update just made: NaN weights would fail the next collection's sampling.
        params = getattr(self.policy, "named_parameters", None)
        bad = None if params is None else _non_finite(dict(params()))
        if bad is not None:
            self._diverged(f"the policy's {bad} holds NaN or inf")
        self.collector.update_policy_weights_()
        scalars.update(self.log.scalars())
        log_scalars(self.logger, scalars, step=self.log.frames)
        stop = self.log.done(cfg)
        if stop or self.batches % cfg.checkpoint_every == 0:
            state = learner_state()
            weights = {k: v for k, v in state.items() if k not in _DATA_ENTRIES}
            bad = _non_finite(weights)
            if bad is not None:
                self._diverged(f"{bad} holds NaN or inf")
            state.update(
                env=self.env.state_dict(),
                collector=collection_state(self.collector),
                log=self.log.state_dict(),
                batches=self.batches,
                rng=rng_state(),
            )
            self.run.save(cfg, state)
            self.saved = self.batches
        return stop

    def _diverged(self, what: str):
        """Stop the collector and raise :class:`TrainingDiverged` naming ``what``."""
        self.collector.shutdown()
        self.log.close()
        if self.saved is None:
            kept = "no checkpoint was written before it"
        else:
            kept = f"{self.run.checkpoint} keeps batch {self.saved}, the last finite state"
        raise TrainingDiverged(
            f"training diverged at batch {self.batches}: {what} (a learning rate too "
            f"large?); stopped without saving it, {kept}"
        )

    def finish(self, actor, t0: float, **parts) -> TrainResult:
        """Stop the collector, close the log, write ``policy.pt`` (``actor``'s greedy
        policy) and return the :class:`~casn_marl.training.result.TrainResult` (its
        ``wall_s`` counted from ``t0``, a ``time.time()``)."""
        self.collector.shutdown()
        self.log.close()
        return finish(self.cfg, self.run, self.env, actor, self.log, t0, **parts)


def _non_finite(tree, name: str = "") -> str | None:
    """The dotted name of the first floating tensor in ``tree`` (nested dicts, lists and
    tuples) holding NaN or inf, or None."""
    if isinstance(tree, torch.Tensor):
        return name if tree.is_floating_point() and not torch.isfinite(tree).all() else None
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, list | tuple):
        items = enumerate(tree)
    else:
        return None
    for key, value in items:
        found = _non_finite(value, f"{name}.{key}" if name else str(key))
        if found is not None:
            return found
    return None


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
