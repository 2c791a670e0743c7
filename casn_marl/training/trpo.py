"""TRPO (and CASN-TRPO): one explicit loop on TorchRL's Collector and GAE.

TorchRL has no TRPO; the update is :class:`~casn_marl.algorithms.trpo.TRPO`. For each
collected ``[B, T]`` batch: GAE advantages (CrowdNav's per-step discount), one natural
gradient step of the policy (Fisher-vector products on ``loss.fisher_fraction`` of the
batch, conjugate gradient, a line search within ``loss.max_kl``), an Adam regression of
the value on the GAE targets, then the policy weights to the collector, the logs and a
checkpoint every ``checkpoint_every`` batches.
"""

from __future__ import annotations

import time

import torch

from ..algorithms.trpo import TRPO
from ..checkpoint import rng_state
from ..models import make_actor_critic
from ..world import worker_row_dim
from .common import (
    RunDir,
    advance_curriculum,
    collection_state,
    log_scalars,
    make_env,
    start_collection,
)
from .config import TRPOConfig
from .imitation import warm_start_policy
from .result import finish

__all__ = ["train"]


def train(cfg: TRPOConfig, run: RunDir, state: dict | None = None, progress: bool = True):
    """Train TRPO into ``run``; ``state``, a checkpoint, continues an earlier run.

    Returns:
        A :class:`~casn_marl.training.result.TrainResult`.
    """
    t0 = time.time()
    torch.manual_seed(cfg.seed)
    env = make_env(cfg)
    actor, critic = make_actor_critic(
        env.full_action_spec_unbatched, worker_dim=worker_row_dim(env.config.observe_worker_type)
    )
    actor, critic = actor.to(env.device), critic.to(env.device)
    trpo = TRPO(
        actor,
        critic,
        max_kl=cfg.loss.max_kl,
        damping=cfg.loss.damping,
        cg_iters=cfg.loss.cg_iters,
        fisher_fraction=cfg.loss.fisher_fraction,
        backtrack_coeff=cfg.loss.backtrack_coeff,
        value_lr=cfg.optim.value_lr,
        value_epochs=cfg.optim.value_epochs,
        value_minibatch_size=cfg.optim.value_minibatch_size,
        lmbda=cfg.loss.lmbda,
        gamma=cfg.step_gamma,
    )

    if state is not None:
        actor.load_state_dict(state["actor"])
        critic.load_state_dict(state["critic"])
        trpo.value_optimizer.load_state_dict(state["optim"])
        env.load_state_dict(state["env"])
    elif cfg.imitation.episodes > 0:
        warm_start_policy(cfg, actor, critic)

    collector, logger, log, batches = start_collection(cfg, run, env, actor, state, progress)

    for batch in collector:
        batches += 1
        log.add(batch)
        scalars = advance_curriculum(env, collector, batch)

        stats = trpo.update(batch)
        collector.update_policy_weights_()

        scalars.update({k: float(v) for k, v in stats.items()})
        scalars.update(log.scalars())
        log_scalars(logger, scalars, step=log.frames)
        stop = log.done(cfg)
        if stop or batches % cfg.checkpoint_every == 0:
            run.save(
                cfg,
                {
                    "actor": actor.state_dict(),
                    "critic": critic.state_dict(),
                    "optim": trpo.value_optimizer.state_dict(),
                    "env": env.state_dict(),
                    "collector": collection_state(collector),
                    "log": log.state_dict(),
                    "batches": batches,
                    "rng": rng_state(),
                },
            )
        if stop:
            break
    collector.shutdown()
    log.close()
    return finish(cfg, run, env, actor, log, t0, critic=critic, trpo=trpo)
