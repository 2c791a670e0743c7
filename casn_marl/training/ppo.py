"""PPO (and CASN-PPO): one explicit loop on TorchRL's Collector, ClipPPOLoss and GAE.

``train(cfg, run)`` reads top to bottom, like TorchRL's sota-implementations: for each
collected ``[B, T]`` batch, GAE (CrowdNav's per-step discount ``gamma ** (dt v_pref)`` of
the env's world)
with the critic as it is (one pass: :func:`~casn_marl.algorithms.values.bootstrap_values`),
the batch into a replay buffer with ``SamplerWithoutReplacement``, ``optim.epochs``
passes of minibatches of ``optim.minibatch_size`` frames through ``ClipPPOLoss`` and
Adam, then the policy weights to the collector, the logs and a checkpoint every
``checkpoint_every`` batches.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from torchrl.objectives.value import GAE

from ..algorithms.values import bootstrap_values
from ..checks import Float, Positive, check
from .base import MAX_BATCH, MAX_EPOCHS, TrainConfig, step_discount
from .envs import ROBOT_KEYS, actor_critic_for, make_env
from .imitation import warm_start_policy
from .loop import Loop
from .rundir import RunDir

__all__ = [
    "PPOLoss",
    "PPOOptim",
    "PPOConfig",
    "ROBOT_KEYS",
    "train",
    "make_ppo_loss",
    "make_gae",
]

_POSITIVE = Float(low=0, open_low=True)


@dataclass
class PPOLoss:
    """``ClipPPOLoss`` and GAE (``[loss]``)."""

    clip_epsilon: float = field(default=0.2, metadata=check(_POSITIVE))
    entropy_coef: float = field(default=0.01, metadata=check(Float(low=0)))
    critic_coef: float = field(default=1.0, metadata=check(Float(low=0)))
    lmbda: float = field(default=0.95, metadata=check(Float(low=0, high=1)))


@dataclass
class PPOOptim:
    """Adam over the actor and the critic (``[optim]``): ``epochs`` passes over each
    batch in minibatches of ``minibatch_size`` frames drawn without replacement."""

    lr: float = field(default=3e-4, metadata=check(_POSITIVE))
    epochs: int = field(default=2, metadata=check(Positive(high=MAX_EPOCHS)))
    minibatch_size: int = field(default=4096, metadata=check(Positive(high=MAX_BATCH)))
    max_grad_norm: float = field(default=0.5, metadata=check(_POSITIVE))


@dataclass
class PPOConfig(TrainConfig):
    """PPO (``learner = "ppo"``): the shared tables, ``[loss]`` (:class:`PPOLoss`) and
    ``[optim]`` (:class:`PPOOptim`)."""

    learner: str = "ppo"
    loss: PPOLoss = field(default_factory=PPOLoss)
    optim: PPOOptim = field(default_factory=PPOOptim)


def make_ppo_loss(cfg: PPOConfig, actor, critic, gamma: float | None = None) -> ClipPPOLoss:
    """``ClipPPOLoss`` on the robot group's keys, with GAE at the per-step ``gamma``
    (None: :attr:`~casn_marl.training.base.TrainConfig.step_gamma`).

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
    loss.make_value_estimator(
        ValueEstimators.GAE, lmbda=cfg.loss.lmbda, gamma=cfg.step_gamma if gamma is None else gamma
    )
    return loss


def make_gae(cfg: PPOConfig, gamma: float | None = None) -> GAE:
    """TorchRL's GAE at the per-step ``gamma`` on the robot group's keys, reading the
    values that :func:`~casn_marl.algorithms.values.bootstrap_values` wrote (one critic
    pass, not two)."""
    gamma = cfg.step_gamma if gamma is None else gamma
    gae = GAE(gamma=gamma, lmbda=cfg.loss.lmbda, value_network=None)
    gae.set_keys(**{k: v for k, v in ROBOT_KEYS.items() if k not in ("action", "sample_log_prob")})
    return gae


def train(cfg: PPOConfig, run: RunDir, state: dict | None = None, progress: bool = True):
    """Train PPO into ``run`` until ``cfg``'s budget is spent (``state``: the checkpoint
    of a stopped run, continued from its next batch).

    Returns the :class:`~casn_marl.training.result.TrainResult` (``actor``: the categorical
    actor; ``parts``: ``critic``, ``loss`` and ``gae``)."""
    t0 = time.time()
    torch.manual_seed(cfg.seed)
    env = make_env(cfg)
    actor, critic = actor_critic_for(env)
    gamma = step_discount(cfg.gamma, env.config)
    loss = make_ppo_loss(cfg, actor, critic, gamma)
    gae = make_gae(cfg, gamma)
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

    def learner_state() -> dict:
        """This learner's part of a checkpoint."""
        return {
            "loss": loss.state_dict(),
            "optim": optim.state_dict(),
        }

    loop = Loop(cfg, run, env, actor, state, progress)

    for batch in loop.collector:
        scalars = loop.start_batch(batch)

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

        scalars.update({k: sum(d[k] for d in losses) / len(losses) for k in losses[0]})
        if loop.end_batch(scalars, learner_state):
            break
    return loop.finish(actor, t0, critic=critic, loss=loss, gae=gae)
