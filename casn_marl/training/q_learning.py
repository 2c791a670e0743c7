"""Model-free DQN (CASN-DQN-Q / DQN-Q): one explicit loop on TorchRL's DQNLoss.

For each collected ``[B, T]`` batch: the transitions into a ``TensorDictReplayBuffer``,
``optim.updates_per_frame`` gradient steps per collected frame of double DQN
(``DQNLoss``, CrowdNav's per-step discount of the env's world) on minibatches of
``optim.batch_size`` (Adam, or SGD with momentum: ``optim.optimizer``),
epsilon (``EGreedyModule``) annealed by finished episodes, the target network copied
every ``loss.target_update_episodes`` episodes by ``HardUpdate`` (or ``SoftUpdate`` each
batch when ``loss.tau`` > 0). The paper's CASN-DQN is the value-based learner
(:mod:`casn_marl.training.v_learning`); this one is kept as an ablation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from ..checks import Bool, Float, OneOf, Positive, check
from ..models import make_qvalue_actor
from ..world import worker_row_dim
from .base import TrainConfig, step_discount
from .envs import ROBOT_KEYS, make_env
from .imitation import demonstrations_for, pretrain_q
from .loop import Loop
from .rundir import RunDir
from .schedules import EpisodePeriod, UpdateCounter, epsilon_at, schedule_state
from .v_learning import ValueOptim

__all__ = ["DQNLossConfig", "DQNOptim", "DQNConfig", "train"]


@dataclass
class DQNLossConfig:
    """TorchRL's ``DQNLoss`` (``[loss]``); ``tau`` > 0 switches to a soft target update."""

    double_dqn: bool = field(default=True, metadata=check(Bool()))
    loss_function: str = field(
        default="smooth_l1", metadata=check(OneOf(["smooth_l1", "l2", "l1"]))
    )
    target_update_episodes: int = field(default=50, metadata=check(Positive()))
    tau: float = field(default=0.0, metadata=check(Float(low=0, high=1)))


@dataclass
class DQNOptim(ValueOptim):
    """The optimiser on replay minibatches (``[optim]``): the fields of
    :class:`~casn_marl.training.v_learning.ValueOptim`, Adam by default (``optimizer =
    "sgd"`` is SGD with ``momentum``), plus gradient clipping."""

    optimizer: str = field(default="adam", metadata=check(OneOf(["sgd", "adam"])))
    updates_per_frame: float = field(default=0.0025, metadata=check(Float(low=0)))
    max_grad_norm: float = field(default=10.0, metadata=check(Float(low=0, open_low=True)))


@dataclass
class DQNConfig(TrainConfig):
    """Model-free DQN (``learner = "dqn"``): the shared tables, ``[loss]``
    (:class:`DQNLossConfig`: TorchRL's ``DQNLoss`` and the target updates) and ``[optim]``
    (:class:`DQNOptim`: the optimiser, the replay memory and epsilon-greedy)."""

    learner: str = "dqn"
    loss: DQNLossConfig = field(default_factory=DQNLossConfig)
    optim: DQNOptim = field(default_factory=DQNOptim)


def train(cfg: DQNConfig, run: RunDir, state: dict | None = None, progress: bool = True):
    """Train model-free DQN into ``run``; ``state`` continues an earlier run.

    Returns:
        A :class:`~casn_marl.training.result.TrainResult`; its ``actor`` is the greedy
        Q actor.
    """
    t0 = time.time()
    torch.manual_seed(cfg.seed)
    env = make_env(cfg)
    action_spec = env.full_action_spec_unbatched
    masked = env.config.robot_action_mask  # greedy and random actions among the allowed
    actor = make_qvalue_actor(
        action_spec,
        worker_dim=worker_row_dim(env.config.observe_worker_type),
        action_mask=masked,
    )
    actor = actor.to(env.device)
    egreedy = EGreedyModule(
        env.full_action_spec["robot", "action"],
        eps_init=cfg.optim.eps_start,
        eps_end=cfg.optim.eps_end,
        action_key=("robot", "action"),
        action_mask_key=("robot", "observation", "action_mask") if masked else None,
    )
    policy = TensorDictSequential(actor, egreedy)
    loss = DQNLoss(
        actor,
        loss_function=cfg.loss.loss_function,
        delay_value=True,
        double_dqn=cfg.loss.double_dqn,
        action_space=action_spec["robot", "action"],
    )
    loss.set_keys(
        action_value=("robot", "action_value"),
        value=("robot", "chosen_action_value"),
        **{k: ROBOT_KEYS[k] for k in ("action", "reward", "done", "terminated")},
    )
    loss.make_value_estimator(gamma=step_discount(cfg.gamma, env.config))
    if state is not None:
        # Runs checkpointed before ``optimizer`` was honoured said "sgd" and ran Adam:
        # a resumed run keeps the optimiser its state belongs to.
        cfg.optim.optimizer = state.get("optimizer", "adam")
    optim = cfg.optim.make_optimizer(loss.parameters())
    soft = cfg.loss.tau > 0
    target_update = (
        SoftUpdate(loss, tau=cfg.loss.tau)
        if soft
        else HardUpdate(loss, value_network_update_interval=1)
    )
    replay = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.optim.buffer_size, device=cfg.collector.device),
        batch_size=cfg.optim.batch_size,
    )
    updates = UpdateCounter(cfg.optim.updates_per_frame)
    copies = EpisodePeriod(cfg.loss.target_update_episodes)

    if state is not None:
        for part, module in (("loss", loss), ("optim", optim), ("replay", replay), ("env", env)):
            module.load_state_dict(state[part])
        egreedy.eps.fill_(float(state["eps"]))
        updates.carry, copies.last = float(state["update_carry"]), int(state["copied_at"])
    elif cfg.imitation.episodes > 0:
        im = cfg.imitation
        pretrain_q(
            actor,
            demonstrations_for(cfg),
            epochs=im.epochs,
            lr=im.lr,
            batch_size=im.batch_size,
            seed=cfg.seed,
        )
        loss.target_value_network_params.update_(loss.value_network_params)

    def learner_state() -> dict:
        """This learner's part of a checkpoint."""
        return {
            "loss": loss.state_dict(),
            "optim": optim.state_dict(),
            "optimizer": cfg.optim.optimizer,
            "replay": replay.state_dict(),
            **schedule_state(updates, copies, float(egreedy.eps)),
        }

    loop = Loop(cfg, run, env, policy, state, progress)

    for batch in loop.collector:
        scalars = loop.start_batch(batch)
        replay.extend(batch.reshape(-1))

        losses = []
        for _ in range(updates(batch.numel())):
            out = loss(replay.sample())
            out["loss"].backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.optim.max_grad_norm)
            optim.step()
            optim.zero_grad(set_to_none=True)
            losses.append(out["loss"].detach())
            if soft:
                target_update.step()
        o = cfg.optim
        episodes = loop.log.episodes
        egreedy.eps.fill_(epsilon_at(episodes, o.eps_start, o.eps_end, o.eps_decay_episodes))
        if not soft and copies.due(episodes):
            target_update.step()

        if losses:
            scalars["loss"] = float(torch.stack(losses).mean())
        scalars["epsilon"] = float(egreedy.eps)
        if loop.end_batch(scalars, learner_state):
            break
    return loop.finish(actor, t0, loss=loss, replay=replay, policy=policy)
