"""SARL (and CASN-SARL) as CrowdNav trains it, on TorchRL: value learning with a lookahead.

SARL learns a state value ``V(s)``, not Q-values; its policy is the one-step lookahead
``argmax_a r(s, a) + gamma^(dt v_pref) V(s')`` over the 81 actions
(:func:`~casn_marl.algorithms.sarl.sarl_lookahead`). CrowdNav's recipe, followed here:

- collection: the lookahead on the env's own world, epsilon-greedy, epsilon falling
  linearly over *episodes* (0.5 -> 0.1 over 4000 in CrowdNav's config);
- memory: ``(s, y)`` pairs whose TD target ``y = r + gamma^(dt v_pref) V_target(s')``
  (``r`` on the episode's last transition) is **fixed when the transition is stored**;
  only success and collision episodes are stored (timeouts are dropped);
- update: MSE(V(s), y) over minibatches of 100, SGD with momentum 0.9;
- target network: a hard copy every 50 episodes (``run.target_update_episodes``; a soft
  update when ``run.tau`` > 0, as in :func:`~casn_marl.training.dqn.build_dqn`);
- warm start: ORCA demonstrations (safety space 0.15) whose Monte-Carlo returns V is
  regressed to (50 epochs, lr 0.01); they stay in the replay memory, which CrowdNav
  shares between imitation and RL.

TorchRL provides the collector, the trainer and its hook points, the replay buffer
(``TensorDictReplayBuffer`` over ``LazyTensorStorage``), the functional loss base
(``LossModule`` with target parameters) and ``HardUpdate``. Hand-written here: the
collector policy (TorchRL has no model-based action selection), the 20-line MSE loss on a
*stored* target (TorchRL's value estimators recompute targets at every update), and the
memory hook that fixes the targets and drops timeouts.

Batched collection differs from CrowdNav's one-episode-at-a-time loop in one respect:
``num_envs`` episodes run at once and a collected batch holds ``frames_per_batch`` steps,
so episodes span batches. An episode's transitions therefore wait in the memory hook
(checkpointed with it) until the episode ends; then their targets are computed with the
target network of that moment, as CrowdNav's ``update_memory`` does after each episode.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.objectives import HardUpdate, LossModule, SoftUpdate
from torchrl.trainers import TargetNetUpdaterHook, TrainerHookBase

from ..algorithms.sarl import sarl_lookahead, sarl_value_target
from ..core import worker_row_dim
from ..models import make_value_module, observation_keys
from .common import EpisodeLog, make_collector, make_env, make_trainer, register_curriculum
from .config import RunConfig
from .dqn import EpisodeSchedule
from .imitation import demonstrations_for

__all__ = [
    "build_sarl",
    "SARLLookaheadPolicy",
    "SARLValueLoss",
    "SARLMemory",
    "memory_entries",
    "pretrain_value",
]

# What the memory hook reads of each collected transition (flattened to "a.b.c" keys
# while an episode is pending, so that the pending store is a flat, checkpointable dict).
_TRANSITION_KEYS = (
    ("robot", "observation"),
    ("next", "robot", "observation"),
    ("next", "robot", "reward"),
    ("next", "robot", "terminated"),
    ("next", "robot", "info", "episode_seed"),
    ("next", "done"),
    ("next", "truncated"),
)


class SARLLookaheadPolicy(TensorDictModuleBase):
    """The collector policy: SARL's epsilon-greedy lookahead on the env's world.

    It ignores the observation in the TensorDict: the lookahead needs the world's full
    state (positions, goals, the workers' next commands), which ``env.world`` holds at the
    moment the collector asks for an action. Writes ``("robot", "action")`` ``[B, 1]``.

    Exploration draws from torch's global RNG (checkpointed by the trainer). As
    TorchRL's ``EGreedyModule``, it explores only under ``ExplorationType.RANDOM`` (the
    collector's default) and is greedy under ``DETERMINISTIC``.

    The workers' commands are computed by the lookahead and again by the env's step:
    :class:`~casn_marl.torchrl.CASNEnv` takes explicit worker velocities only with
    ``workers_as_agents``, so they cannot be handed over (the two calls agree: the
    policies are deterministic functions of the world's state). The second batched ORCA
    call costs about 4-5 ms per step at 8-32 envs, ~10% of a collection step and ~2% of a
    training iteration, which the 100 minibatch updates dominate.

    Args:
        env: the :class:`~casn_marl.torchrl.CASNEnv` being collected from (not registered
            as a submodule: the policy's state is the value network and ``eps`` only).
        value: the value module (:func:`~casn_marl.models.make_value_module`).
        gamma: discount per second, applied as ``gamma^(dt v_pref)``.
        eps_init: initial exploration probability (the ``eps`` buffer, which
            :class:`~casn_marl.training.dqn.EpisodeSchedule` anneals).
    """

    def __init__(self, env, value: TensorDictModuleBase, gamma: float, eps_init: float):
        super().__init__()
        self.__dict__["env"] = env
        self.value = value
        self.gamma = gamma
        self.register_buffer("eps", torch.tensor(float(eps_init)))
        self.in_keys = []
        self.out_keys = [("robot", "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        explore = exploration_type() in (ExplorationType.RANDOM, None)
        result = sarl_lookahead(
            self.env.world, self.value, self.gamma, epsilon=float(self.eps) if explore else 0.0
        )
        tensordict.set(("robot", "action"), result.action[:, None])
        return tensordict


class SARLValueLoss(LossModule):
    """CrowdNav's value loss on stored targets: ``MSE(V(s), y)``.

    The target network's parameters live here as ``target_value_network_params`` (buffers,
    not trained), so TorchRL's :class:`~torchrl.objectives.HardUpdate` copies them and the
    loss's ``state_dict`` holds both networks.

    Args:
        value_network: the value module writing ``(group, "state_value")`` ``[..., 1]``.
        group: the TensorDict group of the observation.

    Keys (``set_keys``): ``value`` (``("robot", "state_value")``) and ``value_target``
    (``("robot", "value_target")``, ``[M, 1, 1]`` in the sampled minibatch).
    """

    @dataclass
    class _AcceptedKeys:
        value: NestedKey = ("robot", "state_value")
        value_target: NestedKey = ("robot", "value_target")

    default_keys = _AcceptedKeys
    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(self, value_network: TensorDictModuleBase, group: str = "robot"):
        super().__init__()
        self.convert_to_functional(value_network, "value_network", create_target_params=True)
        self.observation_keys = observation_keys(group)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator: the targets are stored with the data

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``tensordict [M]`` with the observation and the stored target ->
        ``loss_value`` (scalar)."""
        with self.value_network_params.to_module(self.value_network):
            value = self.value_network(tensordict.select(*self.observation_keys))
        value = value.get(self.tensor_keys.value)
        target = tensordict.get(self.tensor_keys.value_target).reshape(value.shape)
        loss = torch.nn.functional.mse_loss(value, target)
        return TensorDict({"loss_value": loss})

    @contextmanager
    def target_network(self):
        """The value module with the target parameters swapped in, for the ``with`` block."""
        with self.target_value_network_params.to_module(self.value_network):
            yield self.value_network


def memory_entries(observation: TensorDictBase, value_target: torch.Tensor) -> TensorDict:
    """Replay-memory rows ``[M]``: CrowdNav's ``(state, value)`` pairs.

    Args:
        observation: the robot's observation ``[M, 1, ...]`` (``robot_state``,
            ``workers``, ``worker_mask``).
        value_target: ``[M, ...]`` with M * 1 elements.

    Returns:
        ``("robot", "observation", ...)`` and ``("robot", "value_target")`` ``[M, 1, 1]``.
    """
    m = value_target.shape[0]
    rows = {("robot", "observation", k): observation.get(k) for k in observation.keys()}
    rows[("robot", "value_target")] = value_target.reshape(m, 1, 1).to(torch.float32)
    return TensorDict(rows, batch_size=[m])


class SARLMemory(TrainerHookBase):
    """The ``"batch_process"`` hook that fills the replay memory as CrowdNav does.

    For each collected batch ``[B, T]``: the transitions join those of episodes still
    running; every episode that ended in the batch is resolved: if it ended in success or
    collision (or ``drop_timeouts`` is off) its transitions get their TD targets from
    the target network *now* and enter the buffer, else they are dropped. Without
    ``drop_timeouts`` the transitions are stored as they arrive.

    The target is ``r + gamma^(dt v_pref) V_target(s')``, and ``r`` where the step
    terminated (success or collision: ``("next", "robot", "terminated")``). A kept
    timeout step (``drop_timeouts`` off) is truncated, not terminated, so it bootstraps.

    The hook returns nothing, so later hooks (the episode log) still see the whole batch.
    Episodes are told apart by their episode seed (unique per episode of one env object;
    see :class:`~casn_marl.torchrl.CASNEnv`).

    Args:
        replay_buffer: the TorchRL replay buffer.
        loss: the :class:`SARLValueLoss` (its target network).
        gamma: discount per second; ``time_step``: dt. ``v_pref`` is read from the next
            observation's ``robot_state[..., 1]``.
        drop_timeouts: CrowdNav's rule (default).
    """

    def __init__(
        self,
        replay_buffer,
        loss: SARLValueLoss,
        gamma: float,
        time_step: float,
        drop_timeouts: bool = True,
    ):
        self.replay_buffer, self.loss = replay_buffer, loss
        self.gamma, self.time_step = gamma, time_step
        self.drop_timeouts = drop_timeouts
        self.pending: TensorDict | None = None  # [P], flat keys
        self.stored = 0
        self.dropped = 0

    def __call__(self, batch: TensorDictBase) -> None:
        new = batch.select(*_TRANSITION_KEYS).reshape(-1).flatten_keys(".")
        mask = batch.get(("collector", "mask"), None)
        if mask is not None:
            new = new[mask.reshape(-1)]
        if not self.drop_timeouts:
            self.store(new)
            return
        flat = new if self.pending is None else torch.cat([self.pending, new])
        done = new.get("next.done").reshape(-1)
        ended = new.get("next.robot.info.episode_seed").reshape(-1)[done]
        timed_out = new.get("next.truncated").reshape(-1)[done]
        seed = flat.get("next.robot.info.episode_seed").reshape(-1)
        resolved = torch.isin(seed, ended)
        keep = torch.isin(seed, ended[~timed_out])
        self.store(flat[keep])
        self.dropped += int((resolved & ~keep).sum())
        self.pending = flat[~resolved]

    def value_targets(self, transitions: TensorDictBase) -> torch.Tensor:
        """``[M, 1]`` TD targets of flat transitions ``[M]``, with the current target net."""
        nxt = transitions.get("next").get("robot").get("observation")
        observation = {k: nxt.get(k) for k in ("robot_state", "workers", "worker_mask")}
        with self.loss.target_network() as target:
            return sarl_value_target(
                transitions.get(("next", "robot", "reward"))[..., 0],
                observation,
                transitions.get(("next", "robot", "terminated"))[..., 0],
                target,
                gamma=self.gamma,
                time_step=self.time_step,
                v_pref=observation["robot_state"][..., 1],
            )

    def store(self, flat: TensorDictBase) -> None:
        """Fix the targets of flat-key transitions ``[M]`` and extend the buffer."""
        if flat.shape[0] == 0:
            return
        transitions = flat.unflatten_keys(".")
        target = self.value_targets(transitions)
        self.replay_buffer.extend(memory_entries(transitions.get(("robot", "observation")), target))
        self.stored += flat.shape[0]

    def sample(self, batch: TensorDictBase) -> TensorDictBase:
        """The ``"process_optim_batch"`` op: a minibatch, or no update while memory is empty."""
        if len(self.replay_buffer) == 0:
            raise StopIteration  # the trainer ends this batch's optimisation loop
        return self.replay_buffer.sample()

    def register(self, trainer, name: str = "sarl_memory") -> None:
        trainer.register_op("batch_process", self)
        trainer.register_op("process_optim_batch", self.sample)
        trainer.register_module(name, self)

    def state_dict(self) -> dict:
        pending = {} if self.pending is None else self.pending.to_dict()
        return {"pending": pending, "stored": self.stored, "dropped": self.dropped}

    def load_state_dict(self, state: dict) -> None:
        pending = state["pending"]
        if pending:
            size = next(iter(pending.values())).shape[0]
            self.pending = TensorDict(pending, batch_size=[size])
        else:
            self.pending = None
        self.stored, self.dropped = int(state["stored"]), int(state["dropped"])


def pretrain_value(
    value: TensorDictModuleBase,
    demos: TensorDictBase,
    *,
    epochs: int = 50,
    lr: float = 0.01,
    batch_size: int = 100,
    seed: int = 0,
) -> list[float]:
    """CrowdNav's imitation phase: regress V to the demonstrations' Monte-Carlo returns.

    MSE, SGD with momentum 0.9 (CrowdNav's ``Trainer``), shuffled minibatches.

    Args:
        value: the value module.
        demos: :func:`~casn_marl.training.imitation.collect_demonstrations` output ``[M]``
            (``("robot", "observation")`` and ``("robot", "mc_return")`` ``[M, 1, 1]``).
        epochs, lr, batch_size: CrowdNav: 50, 0.01, 100.
        seed: of the shuffling generator (not the global RNG).

    Returns:
        The mean loss of each epoch.
    """
    params = [p for p in value.parameters() if p.requires_grad]
    optim = torch.optim.SGD(params, lr=lr, momentum=0.9)
    g = torch.Generator().manual_seed(seed)
    obs_keys = observation_keys()
    n, history = demos.shape[0], []
    for _ in range(epochs):
        total = 0.0
        for idx in torch.randperm(n, generator=g).split(batch_size):
            batch = demos[idx]
            target = batch.get(("robot", "mc_return"))
            v = value(batch.select(*obs_keys)).get(("robot", "state_value"))
            loss = torch.nn.functional.mse_loss(v, target.reshape(v.shape))
            optim.zero_grad()
            loss.backward()
            optim.step()
            total += float(loss.detach()) * len(idx)
        history.append(total / max(1, n))
    return history


def build_sarl(
    run: RunConfig,
    out: Path,
    *,
    progress_bar: bool = True,
    drop_timeouts: bool | None = None,
    keep_demonstrations: bool = True,
) -> dict:
    """Assemble a SARL run: env, lookahead collector, memory hook, value loss, trainer.

    Args:
        run: the configuration (``run.lr`` for SGD with momentum 0.9, ``run.batch_size``,
            ``run.optim_steps_per_batch`` minibatches per collected batch, the epsilon and
            target schedules in episodes, ``run.buffer_size``).
        out: the run directory.
        progress_bar: TorchRL's progress bar.
        drop_timeouts: drop the transitions of timeout episodes (CrowdNav); default
            ``run.drop_timeouts`` where the config has it, else True.
        keep_demonstrations: the warm start's demonstrations, with their Monte-Carlo
            returns as targets, stay in the replay memory (CrowdNav's shared memory).

    Returns:
        The same parts as :func:`~casn_marl.training.dqn.build_dqn`: ``trainer``, ``env``,
        ``collector``, ``actor`` (the value module; the greedy policy is the lookahead
        over it), ``policy`` (the epsilon-greedy collector policy), ``loss``,
        ``replay_buffer``, ``optimizer``, ``episode_log``, ``curriculum`` (or None),
        ``warm_start`` and ``run``; plus ``memory`` (the :class:`SARLMemory` hook).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if drop_timeouts is None:
        drop_timeouts = bool(getattr(run, "drop_timeouts", True))
    torch.manual_seed(run.seed)
    env = make_env(run)
    actor = make_value_module(worker_dim=worker_row_dim(env.config.observe_worker_type))
    policy = SARLLookaheadPolicy(env, actor, run.gamma, run.eps_start)
    collector = make_collector(run, env, policy)

    loss = SARLValueLoss(actor)
    # CrowdNav's optimiser for both phases; Adam would change the learning dynamics.
    optimizer = torch.optim.SGD(loss.parameters(), lr=run.lr, momentum=0.9)
    replay_buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(run.buffer_size), batch_size=run.batch_size
    )
    # Allocate the storage now (one zero row, then emptied): the first checkpoint may come
    # before any episode has ended, and TorchRL cannot save an unallocated storage.
    template = env.observation_spec["robot", "observation"].zero()[:1]
    replay_buffer.extend(memory_entries(template, torch.zeros(1)))
    replay_buffer.empty()

    # CrowdNav does not clip gradients (clip_norm=None: the norm is only logged).
    trainer = make_trainer(
        run,
        out,
        collector,
        loss,
        optimizer,
        optim_steps_per_batch=run.optim_steps_per_batch,
        clip_grad_norm=False,
        clip_norm=None,
    )
    memory = SARLMemory(replay_buffer, loss, run.gamma, env.config.time_step, drop_timeouts)
    memory.register(trainer)
    episode_log = EpisodeLog(out, stop_after=run.episodes, progress=progress_bar)
    episode_log.register(trainer)
    if run.tau > 0:  # not CrowdNav's; as build_dqn, for ablations
        TargetNetUpdaterHook(SoftUpdate(loss, tau=run.tau)).register(trainer)
        hard = None
    else:
        hard = HardUpdate(loss, value_network_update_interval=1)
    EpisodeSchedule(run, policy, episode_log, hard).register(trainer)
    curriculum = register_curriculum(trainer, env, collector)

    def warm_start(run: RunConfig, gamma: float) -> None:
        """CrowdNav's imitation phase: ORCA demonstrations, V regressed to their returns,
        target synced; the demonstrations stay in memory (``keep_demonstrations``).

        Args:
            run: the configuration.
            gamma: the *per-step* discount of the Monte-Carlo returns (``step_gamma``).
        """
        demos = demonstrations_for(run, gamma)
        pretrain_value(
            actor,
            demos,
            epochs=run.imitation_epochs,
            lr=run.imitation_lr,
            batch_size=run.batch_size,
            seed=run.seed,
        )
        loss.target_value_network_params.update_(loss.value_network_params)
        if keep_demonstrations:
            replay_buffer.extend(
                memory_entries(
                    demos.get(("robot", "observation")), demos.get(("robot", "mc_return"))
                )
            )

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
        memory=memory,
    )
