"""TRPO (and CASN-TRPO): one explicit loop on TorchRL's Collector and GAE.

TorchRL has no TRPO; the update is :class:`~casn_marl.algorithms.trpo.TRPO`. For each
collected ``[B, T]`` batch: GAE advantages (CrowdNav's per-step discount), one natural
gradient step of the policy (Fisher-vector products on ``loss.fisher_fraction`` of the
batch, conjugate gradient, a line search within ``loss.max_kl``), an Adam regression of
the value on the GAE targets, then the policy weights to the collector, the logs and a
checkpoint every ``checkpoint_every`` batches.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import torch

from ..algorithms.trpo import TRPO
from ..checks import ConfigError, Float, Positive, check
from .base import MAX_BATCH, MAX_EPOCHS, TrainConfig, step_discount
from .envs import actor_critic_for, make_env
from .imitation import warm_start_policy
from .loop import Loop
from .rundir import RunDir

__all__ = ["TRPOLoss", "TRPOOptim", "TRPOConfig", "train"]

_POSITIVE = Float(low=0, open_low=True)
_SHARE = Float(low=0, high=1, open_low=True)


@dataclass
class TRPOLoss:
    """The trust-region step (``[loss]``).

    Attributes:
        max_kl: bound on the mean ``KL(old || new)``.
        lmbda: GAE lambda.
        damping: added to the Fisher-vector product.
        cg_iters: conjugate-gradient iterations.
        fisher_fraction: share of the batch the Fisher-vector products use (Schulman
            et al.: 10 %).
        backtrack_coeff: the line search's shrink factor, from the full natural step
            down (Schulman et al.: 0.5); in (0, 1).
    """

    max_kl: float = field(default=0.01, metadata=check(_POSITIVE))
    lmbda: float = field(default=0.95, metadata=check(Float(low=0, high=1)))
    damping: float = field(default=0.1, metadata=check(Float(low=0)))
    cg_iters: int = field(default=10, metadata=check(Positive(high=MAX_EPOCHS)))
    fisher_fraction: float = field(default=0.1, metadata=check(_SHARE))
    backtrack_coeff: float = field(default=0.5, metadata=check(_SHARE))

    def check_rules(self, where: str) -> None:
        if self.backtrack_coeff == 1:
            raise ConfigError(f"{where}backtrack_coeff: expected < 1, got 1")


@dataclass
class TRPOOptim:
    """The value function's Adam regression (``[optim]``)."""

    value_lr: float = field(default=1e-3, metadata=check(_POSITIVE))
    value_epochs: int = field(default=2, metadata=check(Positive(high=MAX_EPOCHS)))
    value_minibatch_size: int = field(default=4096, metadata=check(Positive(high=MAX_BATCH)))


@dataclass
class TRPOConfig(TrainConfig):
    """TRPO (``learner = "trpo"``)."""

    learner: str = "trpo"
    loss: TRPOLoss = field(default_factory=TRPOLoss)
    optim: TRPOOptim = field(default_factory=TRPOOptim)


def train(cfg: TRPOConfig, run: RunDir, state: dict | None = None, progress: bool = True):
    """Train TRPO into ``run``; ``state``, a checkpoint, continues an earlier run.
    Returns the :class:`~casn_marl.training.result.TrainResult`, ``parts`` holding the
    ``critic`` and the ``trpo`` update."""
    t0 = time.time()
    torch.manual_seed(cfg.seed)
    env = make_env(cfg)
    actor, critic = actor_critic_for(env)
    # TRPO's keywords are the [loss] and [optim] tables' fields.
    trpo = TRPO(
        actor,
        critic,
        gamma=step_discount(cfg.gamma, env.config),
        **dataclasses.asdict(cfg.loss),
        **dataclasses.asdict(cfg.optim),
    )

    if state is not None:
        actor.load_state_dict(state["actor"])
        critic.load_state_dict(state["critic"])
        trpo.value_optimizer.load_state_dict(state["optim"])
        env.load_state_dict(state["env"])
    elif cfg.imitation.episodes > 0:
        warm_start_policy(cfg, actor, critic)

    def learner_state() -> dict:
        """This learner's part of a checkpoint."""
        return {
            "actor": actor.state_dict(),
            "critic": critic.state_dict(),
            "optim": trpo.value_optimizer.state_dict(),
        }

    loop = Loop(cfg, run, env, actor, state, progress)

    for batch in loop.collector:
        scalars = loop.start_batch(batch)

        stats = trpo.update(batch)

        scalars.update({k: float(v) for k, v in stats.items()})
        if loop.end_batch(scalars, learner_state):
            break
    return loop.finish(actor, t0, critic=critic, trpo=trpo)
