"""DQN (and CASN-DQN) on TorchRL: Collector, replay buffer, DQNLoss, Trainer and hooks.

TorchRL provides everything here; the module only wires it: the SARL Q-network behind
``QValueModule`` and ``EGreedyModule`` (epsilon annealed by *episodes*, as the paper
states it), a ``TensorDictReplayBuffer`` filled by ``ReplayBufferTrainer``, double DQN
through ``DQNLoss`` with CrowdNav's per-step discount, and the target network copied every
``target_update_episodes`` finished episodes by ``HardUpdate`` (CrowdNav copies every 50),
or ``SoftUpdate`` when ``tau`` > 0.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate
from torchrl.trainers import ReplayBufferTrainer, TargetNetUpdaterHook, TrainerHookBase

from ..core import worker_row_dim
from ..models import make_qvalue_actor
from .common import (
    EpisodeLog,
    make_collector,
    make_env,
    make_trainer,
    register_curriculum,
    step_gamma,
)
from .config import RunConfig
from .imitation import demonstrations_for, pretrain_q

__all__ = ["build_dqn", "EpisodeSchedule"]


class EpisodeSchedule(TrainerHookBase):
    """Epsilon and hard target updates scheduled in finished episodes (``"post_steps"``).

    Epsilon falls linearly from ``eps_start`` to ``eps_end`` over ``eps_decay_episodes``,
    then stays; every ``target_update_episodes`` the target network is copied.
    """

    def __init__(
        self,
        run: RunConfig,
        egreedy: EGreedyModule,
        episode_log: EpisodeLog,
        target_updater: HardUpdate | None,
    ):
        self.run, self.egreedy, self.log = run, egreedy, episode_log
        self.target_updater = target_updater
        self.copied_at = 0

    def epsilon(self, episodes: int) -> float:
        run = self.run
        frac = min(1.0, episodes / max(1, run.eps_decay_episodes))
        return run.eps_start + frac * (run.eps_end - run.eps_start)

    def __call__(self) -> None:
        episodes = self.log.episodes
        self.egreedy.eps.fill_(self.epsilon(episodes))
        period = self.run.target_update_episodes
        if self.target_updater is not None and episodes // period > self.copied_at // period:
            self.target_updater.step()
            self.copied_at = episodes

    def register(self, trainer, name: str = "episode_schedule") -> None:
        trainer.register_op("post_steps", self)
        trainer.register_module(name, self)

    def state_dict(self) -> dict:
        return {"copied_at": self.copied_at}

    def load_state_dict(self, state: dict) -> None:
        self.copied_at = int(state["copied_at"])


def build_dqn(run: RunConfig, out: Path, *, progress_bar: bool = True) -> dict:
    """Assemble a DQN run: env, collector, policy, loss, replay buffer, trainer, hooks.

    Returns:
        A dict with ``trainer``, ``env``, ``collector``, ``actor`` (greedy),
        ``policy`` (epsilon-greedy), ``loss``, ``replay_buffer``, ``optimizer``,
        ``episode_log`` and ``curriculum`` (or None).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(run.seed)
    env = make_env(run)
    action_spec = env.full_action_spec_unbatched
    actor = make_qvalue_actor(
        action_spec, worker_dim=worker_row_dim(env.config.observe_worker_type)
    )
    egreedy = EGreedyModule(
        env.full_action_spec["robot", "action"],
        eps_init=run.eps_start,
        eps_end=run.eps_end,
        action_key=("robot", "action"),
    )
    policy = TensorDictSequential(actor, egreedy)
    collector = make_collector(run, env, policy)

    loss = DQNLoss(
        actor,
        loss_function="smooth_l1",
        delay_value=True,
        double_dqn=run.double_dqn,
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
    loss.make_value_estimator(gamma=step_gamma(run, env.config.time_step, env.config.robot_v_pref))
    optimizer = torch.optim.Adam(loss.parameters(), lr=run.lr)
    replay_buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(run.buffer_size), batch_size=run.batch_size
    )

    trainer = make_trainer(
        run,
        out,
        collector,
        loss,
        optimizer,
        optim_steps_per_batch=run.optim_steps_per_batch,
        clip_grad_norm=True,
        clip_norm=10.0,
    )
    ReplayBufferTrainer(
        replay_buffer, batch_size=run.batch_size, flatten_tensordicts=True
    ).register(trainer)
    episode_log = EpisodeLog(out, stop_after=run.episodes, progress=progress_bar)
    episode_log.register(trainer)
    if run.tau > 0:
        TargetNetUpdaterHook(SoftUpdate(loss, tau=run.tau)).register(trainer)
        hard = None
    else:
        hard = HardUpdate(loss, value_network_update_interval=1)
    EpisodeSchedule(run, egreedy, episode_log, hard).register(trainer)
    curriculum = register_curriculum(trainer, env, collector)

    def warm_start(run: RunConfig, gamma: float) -> None:
        """CrowdNav's imitation phase: clone ORCA demonstrations, then sync the target."""
        demos = demonstrations_for(run, gamma)
        pretrain_q(
            actor,
            demos,
            epochs=run.imitation_epochs,
            lr=run.imitation_lr,
            batch_size=run.batch_size,
            seed=run.seed,
        )
        loss.target_value_network_params.update_(loss.value_network_params)

    return dict(
        trainer=trainer,
        env=env,
        collector=collector,
        actor=actor,
        policy=policy,
        loss=loss,
        replay_buffer=replay_buffer,
        optimizer=optimizer,
        episode_log=episode_log,
        curriculum=curriculum,
        warm_start=warm_start,
        run=run,
    )
