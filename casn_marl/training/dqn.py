"""Model-free DQN (CASN-DQN-Q / DQN-Q): one explicit loop on TorchRL's DQNLoss.

For each collected ``[B, T]`` batch: the transitions into a ``TensorDictReplayBuffer``,
``optim.updates_per_frame`` gradient steps per collected frame of double DQN
(``DQNLoss``, CrowdNav's per-step discount) on minibatches of ``optim.batch_size``,
epsilon (``EGreedyModule``) annealed by finished episodes, the target network copied
every ``loss.target_update_episodes`` episodes by ``HardUpdate`` (or ``SoftUpdate`` each
batch when ``loss.tau`` > 0). The paper's CASN-DQN is the value-based learner
(:mod:`casn_marl.training.value`); this one is kept as an ablation.
"""

from __future__ import annotations

import time

import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from ..checkpoint import rng_state
from ..models import make_qvalue_actor
from ..world import worker_row_dim
from .common import (
    RunDir,
    advance_curriculum,
    collection_state,
    log_scalars,
    make_env,
    start_collection,
)
from .config import DQNConfig
from .imitation import demonstrations_for, pretrain_q
from .result import finish
from .value import UpdateCounter, epsilon_at

__all__ = ["train"]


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
    actor = make_qvalue_actor(
        action_spec, worker_dim=worker_row_dim(env.config.observe_worker_type)
    )
    actor = actor.to(env.device)
    egreedy = EGreedyModule(
        env.full_action_spec["robot", "action"],
        eps_init=cfg.optim.eps_start,
        eps_end=cfg.optim.eps_end,
        action_key=("robot", "action"),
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
        action=("robot", "action"),
        action_value=("robot", "action_value"),
        value=("robot", "chosen_action_value"),
        reward=("robot", "reward"),
        done=("robot", "done"),
        terminated=("robot", "terminated"),
    )
    loss.make_value_estimator(gamma=cfg.step_gamma)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)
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
    copied_at = 0

    if state is not None:
        loss.load_state_dict(state["loss"])
        optim.load_state_dict(state["optim"])
        replay.load_state_dict(state["replay"])
        env.load_state_dict(state["env"])
        egreedy.eps.fill_(float(state["eps"]))
        updates.carry, copied_at = float(state["update_carry"]), int(state["copied_at"])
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

    collector, logger, log, batches = start_collection(cfg, run, env, policy, state, progress)

    for batch in collector:
        batches += 1
        log.add(batch)
        scalars = advance_curriculum(env, collector, batch)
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
        egreedy.eps.fill_(epsilon_at(log.episodes, o.eps_start, o.eps_end, o.eps_decay_episodes))
        period = cfg.loss.target_update_episodes
        if not soft and log.episodes // period > copied_at // period:
            target_update.step()
            copied_at = log.episodes
        collector.update_policy_weights_()

        if losses:
            scalars["loss"] = float(torch.stack(losses).mean())
        scalars.update(epsilon=float(egreedy.eps), **log.scalars())
        log_scalars(logger, scalars, step=log.frames)
        stop = log.done(cfg)
        if stop or batches % cfg.checkpoint_every == 0:
            run.save(
                cfg,
                {
                    "loss": loss.state_dict(),
                    "optim": optim.state_dict(),
                    "replay": replay.state_dict(),
                    "env": env.state_dict(),
                    "collector": collection_state(collector),
                    "log": log.state_dict(),
                    "batches": batches,
                    "update_carry": updates.carry,
                    "copied_at": copied_at,
                    "eps": float(egreedy.eps),
                    "rng": rng_state(),
                },
            )
        if stop:
            break
    collector.shutdown()
    log.close()
    return finish(cfg, run, env, actor, log, t0, loss=loss, replay=replay, policy=policy)
