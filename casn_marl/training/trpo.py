"""TRPO (and CASN-TRPO) on TorchRL: Collector, Trainer, and the TRPO update as its step.

TorchRL provides the collection, the trainer loop, its hooks and logging; the update is
:class:`~casn_marl.algorithms.trpo.TRPO` (TorchRL has no TRPO loss). A natural-gradient
step is not "a loss and an optimiser", so it runs as the trainer's
:class:`~torchrl.trainers.OptimizationStepper`: one step per collected batch, on the whole
``[B, T]`` batch, which :meth:`TRPO.update` turns into GAE advantages itself (CrowdNav's
per-step discount ``gamma ** (dt * v_pref)``), then a trust-region policy step and an Adam
regression of the value function (``lr``, ``value_epochs``).

The sampled categorical policy collects the data (the collector's exploration is
``RANDOM``); its mode is the greedy policy that ``policy.pt`` stores. The actor/critic
pair and the warm start are shared with :mod:`casn_marl.training.ppo`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.trainers import OptimizationStepper, Trainer

from ..algorithms.trpo import TRPO
from ..core import worker_row_dim
from ..models import make_categorical_actor, make_value_module
from .common import (
    EpisodeLog,
    make_collector,
    make_env,
    make_trainer,
    register_curriculum,
    step_gamma,
)
from .config import RunConfig
from .imitation import demonstrations_for, pretrain_policy_value

__all__ = ["build_trpo", "ActorCritic", "TRPOStepper", "make_policy_warm_start"]


class ActorCritic(nn.Module):
    """The trainable networks of an on-policy run as one module.

    It is the trainer's ``loss_module`` for TRPO, so that ``state_dict()`` (what the
    run's checkpoints save) holds the policy *and* the value network.

    Args:
        actor: the categorical actor (writes ``("robot", "action")``).
        value: the value module (writes ``("robot", "state_value")`` ``[..., 1, 1]``).
    """

    def __init__(self, actor: ProbabilisticActor, value: ValueOperator):
        super().__init__()
        self.actor = actor
        self.value = value

    @classmethod
    def for_env(cls, env) -> ActorCritic:
        """Fresh SARL actor and value networks for ``env``'s observation layout."""
        k = worker_row_dim(env.config.observe_worker_type)
        return cls(
            make_categorical_actor(env.full_action_spec_unbatched, worker_dim=k),
            make_value_module(worker_dim=k),
        )


#: The updater's logs that :class:`TRPOStepper` reports under their own names.
_PASSED_ON = (
    "kl",
    "surrogate_before",
    "step_fraction",
    "accepted",
    "expected_improvement",
    "entropy",
)


class TRPOStepper(OptimizationStepper):
    """The trainer's optimisation step: one :meth:`TRPO.update` on the collected batch.

    Register the trainer with ``optim_steps_per_batch=1`` and no ``process_optim_batch``
    hook, so ``sub_batch`` is the collector's whole ``[B, T]`` batch.

    Returns (from :meth:`step`) float scalars: ``loss_objective`` (minus the surrogate at
    the accepted parameters), ``loss_critic`` (the value regression's mean MSE), ``kl``
    (mean ``KL(old || new)`` measured after the step), ``surrogate_before``,
    ``step_fraction``, ``accepted``, ``expected_improvement`` and ``entropy``.
    """

    def __init__(self, trpo: TRPO):
        self.trpo = trpo

    def step(self, trainer: Trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        logs = self.trpo.update(sub_batch)
        out = {"loss_objective": -logs["surrogate_after"], "loss_critic": logs["value_loss"]}
        out.update({k: logs[k] for k in _PASSED_ON})
        # Floats throughout: the trainer averages the logs and the CSV logger wants numbers.
        return TensorDict({k: v.detach().float() for k, v in out.items()}, batch_size=[])


def make_policy_warm_start(
    actor: ProbabilisticActor, value: ValueOperator
) -> Callable[[RunConfig, float], None]:
    """CrowdNav's imitation phase for a policy learner, as a ``warm_start(run, gamma)``.

    ORCA demonstrations are cloned into the actor (cross-entropy) and their Monte-Carlo
    returns into the value network; the gradients the cloning leaves behind are cleared,
    so the learner's first step does not add them to its own.
    """

    def warm_start(run: RunConfig, gamma: float) -> None:
        demos = demonstrations_for(run, gamma)
        pretrain_policy_value(
            actor,
            value,
            demos,
            epochs=run.imitation_epochs,
            lr=run.imitation_lr,
            batch_size=run.batch_size,
            seed=run.seed,
        )
        for p in (*actor.parameters(), *value.parameters()):
            p.grad = None

    return warm_start


def build_trpo(run: RunConfig, out: Path, *, progress_bar: bool = True) -> dict:
    """Assemble a TRPO run: env, collector, actor and value, TRPO updater, trainer, hooks.

    Returns:
        A dict with ``trainer``, ``env``, ``collector``, ``actor`` (the categorical actor,
        also the collector's ``policy``), ``value``, ``loss`` (an :class:`ActorCritic` holding every
        trainable parameter), ``optimizer`` (the value function's Adam, inside the TRPO
        updater), ``trpo`` (the updater), ``replay_buffer`` (None: on-policy),
        ``episode_log``, ``curriculum`` (or None), ``warm_start`` and ``run``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(run.seed)
    env = make_env(run)
    nets = ActorCritic.for_env(env)
    actor, value = nets.actor, nets.value
    collector = make_collector(run, env, actor)

    trpo = TRPO(
        actor,
        value,
        max_kl=run.max_kl,
        value_lr=run.lr,
        value_epochs=run.value_epochs,
        lmbda=run.lmbda,
        gamma=step_gamma(run, env.config.time_step, env.config.robot_v_pref),
    )

    trainer = make_trainer(
        run,
        out,
        collector,
        nets,
        None,
        optim_steps_per_batch=1,
        optimization_stepper=TRPOStepper(trpo),
    )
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
        loss=nets,
        optimizer=trpo.value_optimizer,
        trpo=trpo,
        replay_buffer=None,
        episode_log=episode_log,
        curriculum=curriculum,
        warm_start=make_policy_warm_start(actor, value),
        run=run,
    )
