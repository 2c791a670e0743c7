"""The paper's DQN (CASN-DQN / DQN): CrowdNav's deep V-learning, one explicit loop.

The learner fits a state value ``V(s)``; its policy is the one-step lookahead
``argmax_a r(s, a) + gamma^(dt v_pref) V(s')`` over the 81 actions
(:func:`~casn_marl.algorithms.sarl.sarl_lookahead`), for all B envs at once. CrowdNav's
recipe, followed here:

- collection: the lookahead on the env's own world, epsilon-greedy, epsilon falling
  linearly over *episodes* (0.5 -> 0.1 over 5000 in the paper);
- memory: ``(s, y)`` pairs whose TD target ``y = r + gamma^(dt v_pref) V_target(s')``
  (``r`` on the episode's last transition) is **fixed when the episode ends**; only
  success and collision episodes are stored (timeouts are dropped);
- update: MSE(V(s), y) over replay minibatches, SGD with momentum 0.9,
  ``optim.updates_per_frame`` gradient steps per collected frame;
- target network: a hard copy every ``loss.target_update_episodes`` finished episodes;
- warm start: ORCA demonstrations whose Monte-Carlo returns V is regressed to; they stay
  in the replay memory, which CrowdNav shares between imitation and RL.

TorchRL provides the collector, the replay buffer (``TensorDictReplayBuffer`` over
``LazyTensorStorage``), the functional loss base (``LossModule`` with target parameters)
and ``HardUpdate``. Hand-written here: the collector policy (TorchRL has no model-based
action selection), the MSE loss on a *stored* target (TorchRL's value estimators
recompute targets at every update), and the memory that fixes the targets.

Episodes span batches (B envs run at once), so an episode's transitions wait in
:class:`SARLMemory` (checkpointed with it) until it ends; their targets then come from
the target network of that moment, as CrowdNav's ``update_memory`` does after each episode.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.objectives import HardUpdate, LossModule

from ..algorithms.sarl import TERMINAL_SCORES, CompiledValue, sarl_lookahead, sarl_value_target
from ..checks import Bool, ConfigError, Float, OneOf, Positive, check
from ..models import make_value_module, network_keys
from ..world import worker_row_dim
from .base import MAX_BATCH, TrainConfig
from .envs import make_env
from .imitation import demonstrations_for, pretrain_value
from .loop import Loop
from .rundir import RunDir
from .schedules import EpisodePeriod, UpdateCounter, epsilon_at, schedule_state

__all__ = [
    "ValueLoss",
    "ValueOptim",
    "ValueConfig",
    "TIMEOUT_TARGETS",
    "train",
    "epsilon_at",
    "SARLLookaheadPolicy",
    "SARLValueLoss",
    "SARLMemory",
    "memory_entries",
    "pretrain_value",
]

#: What a kept timeout's last step targets (``[loss] timeout_target``).
TIMEOUT_TARGETS = ("bootstrap", "zero")
_SHARE = Float(low=0, high=1)


@dataclass
class ValueLoss:
    """CrowdNav's value learning (``[loss]``).

    Attributes:
        drop_timeouts: store only success and collision episodes (CrowdNav).
        timeout_target: with ``drop_timeouts = false``, a timeout's last step bootstraps
            (``"bootstrap"``) or is terminal, target its reward (``"zero"``; ours).
        target_update_episodes: hard target copy period in finished episodes (CrowdNav 50).
        lookahead_terminal: how the policy's lookahead scores a candidate that collides or
            reaches the goal (:func:`~casn_marl.algorithms.sarl.sarl_lookahead`'s
            ``terminal_scores``), in collection and in the saved policy: ``"bootstrap"``
            (CrowdNav's ``reward + gamma * V``) or ``"reward"`` (ours: the reward alone,
            as the TD target of that transition).
        compile_lookahead: score collection's 81 candidates a frame with the
            ``torch.compile``'d value network
            (:class:`~casn_marl.algorithms.sarl.CompiledValue`; docs/performance.md gives
            its speed and compile time); values equal to float rounding, not to the bit;
            eager if compiling fails (inductor needs a C++ compiler). A run that used it
            is evaluated with it.
    """

    drop_timeouts: bool = field(default=True, metadata=check(Bool()))
    timeout_target: str = field(default="bootstrap", metadata=check(OneOf(list(TIMEOUT_TARGETS))))
    target_update_episodes: int = field(default=50, metadata=check(Positive()))
    lookahead_terminal: str = field(
        default="bootstrap", metadata=check(OneOf(list(TERMINAL_SCORES)))
    )
    compile_lookahead: bool = field(default=False, metadata=check(Bool()))

    def check_rules(self, where: str) -> None:
        if self.drop_timeouts and self.timeout_target != "bootstrap":
            raise ConfigError(
                f"{where}timeout_target: {self.timeout_target!r} needs drop_timeouts = false"
                " (dropped timeouts have no target)"
            )


@dataclass
class ValueOptim:
    """The optimiser on the stored targets (``[optim]``), and the exploration.

    Attributes:
        optimizer: ``"sgd"`` (CrowdNav's: SGD with ``momentum``) or ``"adam"`` (ours;
            ``momentum`` unused).
        lr, momentum: CrowdNav's SGD (0.001, 0.9).
        batch_size: replay minibatch.
        updates_per_frame: gradient steps per collected frame (CrowdNav: 100 minibatches
            per ~45-frame episode, about 2; ours 0.01, ten replayed frames per frame).
        buffer_size: replay capacity (CrowdNav 100,000).
        eps_start, eps_end, eps_decay_episodes: epsilon-greedy, linear in episodes.
        keep_demonstrations: the warm start's demonstrations stay in the replay memory.
    """

    optimizer: str = field(default="sgd", metadata=check(OneOf(["sgd", "adam"])))
    lr: float = field(default=1e-3, metadata=check(Float(low=0, open_low=True)))
    momentum: float = field(default=0.9, metadata=check(_SHARE))
    batch_size: int = field(default=1024, metadata=check(Positive(high=MAX_BATCH)))
    updates_per_frame: float = field(default=0.01, metadata=check(Float(low=0)))
    buffer_size: int = field(default=100_000, metadata=check(Positive(high=MAX_BATCH)))
    eps_start: float = field(default=0.5, metadata=check(_SHARE))
    eps_end: float = field(default=0.1, metadata=check(_SHARE))
    eps_decay_episodes: int = field(default=5000, metadata=check(Positive()))
    keep_demonstrations: bool = field(default=True, metadata=check(Bool()))

    def check_rules(self, where: str) -> None:
        if self.batch_size > self.buffer_size:
            raise ConfigError(
                f"{where}batch_size: {self.batch_size} exceeds buffer_size={self.buffer_size}"
            )

    def make_optimizer(self, params) -> torch.optim.Optimizer:
        """``optimizer`` over ``params``: SGD with ``momentum``, or Adam, at ``lr``."""
        if self.optimizer == "adam":
            return torch.optim.Adam(params, lr=self.lr)
        return torch.optim.SGD(params, lr=self.lr, momentum=self.momentum)


@dataclass
class ValueConfig(TrainConfig):
    """The value-based learner (``learner = "value"``): the paper's CASN-DQN / DQN."""

    learner: str = "value"
    loss: ValueLoss = field(default_factory=ValueLoss)
    optim: ValueOptim = field(default_factory=ValueOptim)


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

    The workers' commands are computed once, by the lookahead
    (``CrowdWorld.worker_commands``): the world keeps a stateless policy's answer until
    its state changes, so the env's step that follows reuses it instead of running ORCA
    a second time.

    Args:
        env: the :class:`~casn_marl.torchrl.CASNEnv` being collected from (not registered
            as a submodule: the policy's state is the value network and ``eps`` only).
        value: the value module (:func:`~casn_marl.models.make_value_module`).
        gamma: discount per second, applied as ``gamma^(dt v_pref)``.
        eps_init: initial exploration probability (the ``eps`` buffer, which
            training loop anneals by :func:`epsilon_at`).
        terminal_scores: the lookahead's rule for ending candidates (``loss.lookahead_terminal``).
        compile: score the candidates with the ``torch.compile``'d value network
            (:class:`~casn_marl.algorithms.sarl.CompiledValue`; ``loss.compile_lookahead``).
    """

    def __init__(
        self,
        env,
        value: TensorDictModuleBase,
        gamma: float,
        eps_init: float,
        terminal_scores: str = "bootstrap",
        compile: bool = False,
    ):
        super().__init__()
        self.__dict__["env"] = env
        self.value = value
        # Kept out of the registered modules: the state_dict stays the value network's.
        self.__dict__["scorer"] = CompiledValue(value) if compile else value
        self.gamma = gamma
        self.terminal_scores = terminal_scores
        self.register_buffer("eps", torch.tensor(float(eps_init)))
        self.in_keys = []
        self.out_keys = [("robot", "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        explore = exploration_type() in (ExplorationType.RANDOM, None)
        result = sarl_lookahead(
            self.env.world,
            self.scorer,
            self.gamma,
            epsilon=float(self.eps) if explore else 0.0,
            terminal_scores=self.terminal_scores,
            score_explored=False,  # only the action is used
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
        self.observation_keys = network_keys(group)  # the obstacle rows where observed

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator: the targets are stored with the data

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``tensordict [M]`` with the observation and the stored target ->
        ``loss_value`` (scalar)."""
        with self.value_network_params.to_module(self.value_network):
            value = self.value_network(tensordict.select(*self.observation_keys, strict=False))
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


class SARLMemory:
    """The replay memory filled as CrowdNav fills it (:meth:`add`, once per batch).

    For each collected batch ``[B, T]``: the transitions join those of episodes still
    running; every episode that ended in the batch is resolved: if it ended in success or
    collision (or ``drop_timeouts`` is off) its transitions get their TD targets from
    the target network *now* and enter the buffer, else they are dropped. Without
    ``drop_timeouts`` the transitions are stored as they arrive.

    The target is ``r + gamma^(dt v_pref) V_target(s')``, and ``r`` where the step
    terminated (success or collision: ``("next", "robot", "terminated")``). A kept
    timeout step (``drop_timeouts`` off) is truncated, not terminated, so it bootstraps;
    with ``timeout_target="zero"`` it is a terminal step instead (target ``r``): the
    observation has no clock, so this tells V that where the robot ran out of time is
    worth nothing, where bootstrapping there values stalling as much as what follows it.

    Episodes are told apart by their episode seed (unique per episode of one env object;
    see :class:`~casn_marl.torchrl.CASNEnv`).

    Args:
        replay_buffer: the TorchRL replay buffer.
        loss: the :class:`SARLValueLoss` (its target network).
        gamma: discount per second; ``time_step``: dt. ``v_pref`` is read from the next
            observation's ``robot_state[..., 1]``.
        drop_timeouts: CrowdNav's rule (default).
        timeout_target: ``"bootstrap"`` (default) or ``"zero"``, for kept timeouts.
    """

    def __init__(
        self,
        replay_buffer,
        loss: SARLValueLoss,
        gamma: float,
        time_step: float,
        drop_timeouts: bool = True,
        timeout_target: str = "bootstrap",
    ):
        self.replay_buffer, self.loss = replay_buffer, loss
        self.gamma, self.time_step = gamma, time_step
        self.drop_timeouts = drop_timeouts
        if timeout_target not in TIMEOUT_TARGETS:
            raise ValueError(f"timeout_target: one of {TIMEOUT_TARGETS}, got {timeout_target!r}")
        self.timeout_target = timeout_target
        self.pending: TensorDict | None = None  # [P], flat keys
        self.stored = 0
        self.dropped = 0

    def add(self, batch: TensorDictBase) -> None:
        """Take a collected ``[B, T]`` batch."""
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
        names = [k[-1] for k in network_keys()]  # the obstacle rows where observed
        observation = {k: nxt.get(k) for k in names if k in nxt.keys()}
        terminal = transitions.get(("next", "robot", "terminated"))[..., 0]
        if self.timeout_target == "zero":
            terminal = terminal | transitions.get(("next", "truncated")).reshape(terminal.shape)
        with self.loss.target_network() as target:
            return sarl_value_target(
                transitions.get(("next", "robot", "reward"))[..., 0],
                observation,
                terminal,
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


def train(cfg: ValueConfig, run: RunDir, state: dict | None = None, progress: bool = True):
    """Train the value-based learner into ``run``; ``state`` continues an earlier run.

    Returns:
        A :class:`~casn_marl.training.result.TrainResult`; its ``actor`` is the value
        network (the greedy policy is the lookahead over it).
    """
    t0 = time.time()
    torch.manual_seed(cfg.seed)
    env = make_env(cfg)
    value = make_value_module(worker_dim=worker_row_dim(env.config.observe_worker_type))
    value = value.to(env.device)
    policy = SARLLookaheadPolicy(
        env,
        value,
        cfg.gamma,
        cfg.optim.eps_start,
        cfg.loss.lookahead_terminal,
        compile=cfg.loss.compile_lookahead,
    )
    loss = SARLValueLoss(value)
    # CrowdNav's SGD by default (its imitation phase always uses it, see pretrain_value).
    optim = cfg.optim.make_optimizer(loss.parameters())
    target_update = HardUpdate(loss, value_network_update_interval=1)
    replay = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.optim.buffer_size, device=cfg.collector.device),
        batch_size=cfg.optim.batch_size,
    )
    # Allocate the storage now (one zero row, then emptied): a checkpoint may come before
    # any episode has ended, and TorchRL cannot save an unallocated storage.
    template = env.observation_spec["robot", "observation"].zero()[:1]
    replay.extend(memory_entries(template, torch.zeros(1)))
    replay.empty()
    memory = SARLMemory(
        replay,
        loss,
        cfg.gamma,
        env.config.time_step,
        drop_timeouts=cfg.loss.drop_timeouts,
        timeout_target=cfg.loss.timeout_target,
    )
    updates = UpdateCounter(cfg.optim.updates_per_frame)
    copies = EpisodePeriod(cfg.loss.target_update_episodes)

    if state is not None:
        loss.load_state_dict(state["loss"])
        optim.load_state_dict(state["optim"])
        replay.load_state_dict(state["replay"])
        memory.load_state_dict(state["memory"])
        env.load_state_dict(state["env"])
        updates.carry, copies.last = float(state["update_carry"]), int(state["copied_at"])
        policy.eps.fill_(float(state["eps"]))
    elif cfg.imitation.episodes > 0:
        im = cfg.imitation
        demos = demonstrations_for(cfg)
        pretrain_value(
            value, demos, epochs=im.epochs, lr=im.lr, batch_size=im.batch_size, seed=cfg.seed
        )
        loss.target_value_network_params.update_(loss.value_network_params)
        if cfg.optim.keep_demonstrations:
            replay.extend(
                memory_entries(
                    demos.get(("robot", "observation")), demos.get(("robot", "mc_return"))
                )
            )

    def learner_state() -> dict:
        """This learner's part of a checkpoint."""
        return {
            "loss": loss.state_dict(),
            "optim": optim.state_dict(),
            "replay": replay.state_dict(),
            "memory": memory.state_dict(),
            **schedule_state(updates, copies, float(policy.eps)),
        }

    loop = Loop(cfg, run, env, policy, state, progress)

    for batch in loop.collector:
        scalars = loop.start_batch(batch)
        memory.add(batch)

        losses = []
        for _ in range(updates(batch.numel())):
            if len(replay) == 0:
                break
            out = loss(replay.sample())
            out["loss_value"].backward()
            optim.step()
            optim.zero_grad(set_to_none=True)
            losses.append(out["loss_value"].detach())
        o = cfg.optim
        episodes = loop.log.episodes
        policy.eps.fill_(epsilon_at(episodes, o.eps_start, o.eps_end, o.eps_decay_episodes))
        if copies.due(episodes):
            target_update.step()

        if losses:
            scalars["loss_value"] = float(torch.stack(losses).mean())
        scalars.update(epsilon=float(policy.eps), replay=float(len(replay)))
        if loop.end_batch(scalars, learner_state):
            break
    return loop.finish(value, t0, loss=loss, replay=replay, memory=memory, policy=policy)
