"""PPO (and CASN-PPO): one explicit loop on TorchRL's Collector, ClipPPOLoss and GAE.

``train(cfg, run)`` reads top to bottom, like TorchRL's sota-implementations: for each
collected ``[B, T]`` batch, GAE (CrowdNav's per-step discount ``gamma ** (dt v_pref)``)
with the critic as it is (one pass: :func:`~casn_marl.algorithms.values.bootstrap_values`),
the batch into a replay buffer with ``SamplerWithoutReplacement``, ``optim.epochs``
passes of minibatches of ``optim.minibatch_size`` frames through ``ClipPPOLoss`` and
Adam, then the policy weights to the collector, the logs and a checkpoint every
``checkpoint_every`` batches.
"""

from __future__ import annotations

import time

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from torchrl.objectives.value import GAE

from ..algorithms.values import bootstrap_values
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
from .config import PPOConfig
from .imitation import warm_start_policy
from .result import finish

__all__ = ["train", "make_ppo_loss"]

#: The robot group's keys of TorchRL's losses (log-probs are per group in TorchRL 0.15).
ROBOT_KEYS = dict(
    action=("robot", "action"),
    sample_log_prob=("robot", "action_log_prob"),
    value=("robot", "state_value"),
    reward=("robot", "reward"),
    done=("robot", "done"),
    terminated=("robot", "terminated"),
    advantage=("robot", "advantage"),
    value_target=("robot", "value_target"),
)


def make_ppo_loss(cfg: PPOConfig, actor, critic) -> ClipPPOLoss:
    """``ClipPPOLoss`` on the robot group's keys, with GAE at the run's per-step gamma.

    The loss reads the advantage that :func:`make_gae` wrote into the batch; its own
    estimator (same settings) only serves callers that pass batches without one.
    """
    loss = ClipPPOLoss(
        actor,
        critic,
        clip_epsilon=cfg.loss.clip_epsilon,
        entropy_coeff=cfg.loss.entropy_coef,
        critic_coeff=cfg.loss.critic_coef,
        normalize_advantage=True,
    )
    loss.set_keys(**ROBOT_KEYS)
    loss.make_value_estimator(ValueEstimators.GAE, lmbda=cfg.loss.lmbda, gamma=cfg.step_gamma)
    return loss


def make_gae(cfg: PPOConfig) -> GAE:
    """TorchRL's GAE on the robot group's keys, reading the values that
    :func:`~casn_marl.algorithms.values.bootstrap_values` wrote (one critic pass, not two)."""
    gae = GAE(gamma=cfg.step_gamma, lmbda=cfg.loss.lmbda, value_network=None)
    gae.set_keys(**{k: v for k, v in ROBOT_KEYS.items() if k not in ("action", "sample_log_prob")})
    return gae


def train(cfg: PPOConfig, run: RunDir, state: dict | None = None, progress: bool = True):
    """Train PPO into ``run``; ``state``, a checkpoint, continues an earlier run.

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
    loss = make_ppo_loss(cfg, actor, critic)
    gae = make_gae(cfg)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)

    if state is not None:
        loss.load_state_dict(state["loss"])
        optim.load_state_dict(state["optim"])
        env.load_state_dict(state["env"])
    elif cfg.imitation.episodes > 0:
        warm_start_policy(cfg, actor, critic)

    frames = cfg.collector.frames
    minibatch = min(cfg.optim.minibatch_size, frames)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(frames, device=cfg.collector.device),
        sampler=SamplerWithoutReplacement(drop_last=True),
        batch_size=minibatch,
    )
    collector, logger, log, batches = start_collection(cfg, run, env, actor, state, progress)

    for batch in collector:
        batches += 1
        log.add(batch)
        scalars = advance_curriculum(env, collector, batch)

        with torch.no_grad():
            bootstrap_values(
                critic, batch, done_key=ROBOT_KEYS["done"], terminated_key=ROBOT_KEYS["terminated"]
            )
            gae(batch)
        buffer.empty()
        buffer.extend(batch.reshape(-1))
        losses = []
        for _ in range(cfg.optim.epochs):
            for _ in range(frames // minibatch):
                out = loss(buffer.sample())
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.optim.max_grad_norm)
                optim.step()
                optim.zero_grad(set_to_none=True)
                losses.append({k: float(v.detach().float().mean()) for k, v in out.items()})
        collector.update_policy_weights_()

        scalars.update({k: sum(d[k] for d in losses) / len(losses) for k in losses[0]})
        scalars.update(log.scalars())
        log_scalars(logger, scalars, step=log.frames)
        stop = log.done(cfg)
        if stop or batches % cfg.checkpoint_every == 0:
            run.save(
                cfg,
                {
                    "loss": loss.state_dict(),
                    "optim": optim.state_dict(),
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
    return finish(cfg, run, env, actor, log, t0, critic=critic)
