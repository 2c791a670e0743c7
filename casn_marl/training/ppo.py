"""PPO (and CASN-PPO) on TorchRL: Collector, ClipPPOLoss, GAE, Trainer and hooks.

TorchRL provides everything here; the module only wires it. ``ClipPPOLoss`` reads the
robot group's keys (set explicitly: TorchRL 0.15 keeps log-probs per group, since
``composite_lp_aggregate()`` is False), its ``GAE`` value estimator (CrowdNav's per-step
discount ``gamma ** (dt * v_pref)``) runs at the start of every epoch with the current
critic, as TorchRL's own PPO does, and each epoch walks the collected batch in shuffled
minibatches of about ``batch_size`` frames: ``ppo_epochs`` epochs of
``frames_per_batch // batch_size`` Adam steps per batch (``optim_steps_per_batch`` is an
off-policy setting and is not read).
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from torchrl.trainers import DefaultOptimizationStepper, Trainer, TrainerHookBase

from .common import (
    EpisodeLog,
    make_collector,
    make_env,
    make_trainer,
    register_curriculum,
    step_gamma,
)
from .config import RunConfig
from .trpo import ActorCritic, make_policy_warm_start

__all__ = ["build_ppo", "PPOMinibatches", "ScalarStepper"]

#: Gradient-norm clip of the PPO step (TorchRL's and Stable-Baselines3's PPO default).
MAX_GRAD_NORM = 0.5


class PPOMinibatches(TrainerHookBase):
    """GAE at each epoch's start (``"pre_epoch"``), then its shuffled minibatches
    (``"process_optim_batch"``).

    Args:
        loss: the PPO loss; its value estimator writes ``("robot", "advantage")`` and
            ``("robot", "value_target")`` ``[B, T, 1, 1]`` into the batch.
        minibatches: minibatches per epoch; register the trainer with
            ``optim_steps_per_batch=minibatches`` so each epoch takes every one once.
    """

    def __init__(self, loss: ClipPPOLoss, minibatches: int):
        self.loss = loss
        self.minibatches = minibatches
        self._flat: TensorDictBase | None = None
        self._chunks: list[torch.Tensor] = []

    def pre_epoch(self, batch: TensorDictBase) -> TensorDictBase:
        """Advantages with the critic as it is now; a fresh shuffle of ``[B * T]``."""
        with torch.no_grad():
            self.loss.value_estimator(
                batch,
                params=self.loss.critic_network_params,
                target_params=self.loss.target_critic_network_params,
            )
        self._flat = batch.reshape(-1)
        self._chunks = list(torch.randperm(self._flat.shape[0]).chunk(self.minibatches))
        return batch

    def next_minibatch(self, batch: TensorDictBase) -> TensorDictBase:
        """The next ``[M]`` minibatch of the current epoch (``batch`` is already read)."""
        return self._flat[self._chunks.pop(0)]

    def register(self, trainer: Trainer, name: str = "ppo_minibatches") -> None:
        trainer.register_op("pre_epoch", self.pre_epoch)
        trainer.register_op("process_optim_batch", self.next_minibatch)
        trainer.register_module(name, self)

    # Nothing carries over between batches: each epoch reshuffles from the RNG.
    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


class ScalarStepper(DefaultOptimizationStepper):
    """TorchRL's default loss-and-Adam step, with every log reduced to a float scalar
    (``ClipPPOLoss`` reports ``ESS`` and ``explained_variance`` with the group dims,
    which the scalar loggers skip)."""

    def step(self, trainer: Trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        return super().step(trainer, sub_batch).apply(lambda v: v.float().mean())


def build_ppo(run: RunConfig, out: Path, *, progress_bar: bool = True) -> dict:
    """Assemble a PPO run: env, collector, actor and value, ClipPPOLoss, trainer, hooks.

    Returns:
        A dict with ``trainer``, ``env``, ``collector``, ``actor`` (the categorical actor,
        also the collector's ``policy``), ``value``, ``loss`` (the ``ClipPPOLoss``, holding
        the actor's and the critic's parameters), ``optimizer``, ``replay_buffer`` (None:
        on-policy), ``episode_log``, ``curriculum`` (or None), ``warm_start`` and ``run``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(run.seed)
    env = make_env(run)
    nets = ActorCritic.for_env(env)
    actor, value = nets.actor, nets.value
    collector = make_collector(run, env, actor)

    loss = ClipPPOLoss(
        actor,
        value,
        clip_epsilon=run.clip_epsilon,
        entropy_coeff=run.entropy_coef,
        normalize_advantage=True,
    )
    loss.set_keys(
        action=("robot", "action"),
        sample_log_prob=("robot", "action_log_prob"),
        value=("robot", "state_value"),
        reward=("robot", "reward"),
        done=("robot", "done"),
        terminated=("robot", "terminated"),
        advantage=("robot", "advantage"),
        value_target=("robot", "value_target"),
    )
    loss.make_value_estimator(
        ValueEstimators.GAE,
        lmbda=run.lmbda,
        gamma=step_gamma(run, env.config.time_step, env.config.robot_v_pref),
    )
    optimizer = torch.optim.Adam(loss.parameters(), lr=run.lr)
    minibatches = max(1, run.frames_per_batch // run.batch_size)

    trainer = make_trainer(
        run,
        out,
        collector,
        loss,
        optimizer,
        optim_steps_per_batch=minibatches,
        num_epochs=run.ppo_epochs,
        optimization_stepper=ScalarStepper(),
        clip_grad_norm=True,
        clip_norm=MAX_GRAD_NORM,
    )
    PPOMinibatches(loss, minibatches).register(trainer)
    episode_log = EpisodeLog(out, stop_after=run.episodes, progress=progress_bar)
    episode_log.register(trainer)
    curriculum = register_curriculum(trainer, env, collector)

    return dict(
        trainer=trainer,
        env=env,
        collector=collector,
        actor=actor,
        policy=actor,
        value=value,
        loss=loss,
        optimizer=optimizer,
        replay_buffer=None,
        episode_log=episode_log,
        curriculum=curriculum,
        warm_start=make_policy_warm_start(actor, value),
        run=run,
    )
