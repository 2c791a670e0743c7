"""Training configuration: one dataclass per learner on a shared base, read from TOML.

A trainer file (``trainers/<learner>.toml``) holds the run's top-level fields and one
table per part:

```toml
learner = "ppo"          # what runs: ppo | trpo | value | dqn
reward = "casn"          # eq. 4's per-type zones, or "uniform" (CrowdNav's 0.2 m)
episodes = 10000
gamma = 0.9

[env]                    # EnvConfig: the training CASNEnv
curriculum = "curricula/density_5_to_10.toml"
[collector]              # CollectorConfig: TorchRL's Collector
num_envs = 1024
frames_per_batch = 16384
[loss]                   # the learner's own LossConfig
[optim]                  # the learner's own OptimConfig
[imitation]              # ImitationConfig: the ORCA warm start
[eval]                   # EvalConfig: the test cases after training
```

Every field has one meaning in every learner. The paper's names (``--algo casn-dqn``,
``casn-trpo``, ``dqn``...) are pairs of ``(learner, reward)`` in :data:`ALGORITHMS`.
Errors name the file and the dotted field (``trainers/ppo.toml: optim.lr: ...``).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import get_type_hints

from ..algorithms.sarl import TERMINAL_SCORES
from ..seeds import (
    DEMONSTRATION_STREAM,
    MAX_RUN_SEED,
    MAX_WORKERS,
    RUN_SEED_STRIDE,
    WORKER_SEED_STRIDE,
    run_seed_base,
)
from ..shipped import shipped_file

__all__ = [
    "ALGORITHMS",
    "LEARNERS",
    "EnvConfig",
    "CollectorConfig",
    "BACKENDS",
    "WORKER_SEED_STRIDE",
    "RUN_SEED_STRIDE",
    "DEMONSTRATION_STREAM",
    "MAX_RUN_SEED",
    "episode_seed_base",
    "ImitationConfig",
    "EvalConfig",
    "TrainConfig",
    "PPOConfig",
    "TRPOConfig",
    "ValueConfig",
    "DQNConfig",
    "config_class",
    "load_config",
    "config_from_dict",
    "parse_overrides",
]

#: The paper's ``--algo`` names: ``(learner, reward)``. The paper's DQN is CrowdNav's
#: value-based deep V-learning (a value network and a one-step lookahead, learner
#: ``"value"``); ``casn-dqn-q`` / ``dqn-q`` are model-free DQN on TorchRL's ``DQNLoss``.
ALGORITHMS = {
    "casn-dqn": ("value", "casn"),
    "dqn": ("value", "uniform"),
    "sarl": ("value", "uniform"),
    "casn-sarl": ("value", "casn"),
    "casn-trpo": ("trpo", "casn"),
    "trpo": ("trpo", "uniform"),
    "casn-ppo": ("ppo", "casn"),
    "ppo": ("ppo", "uniform"),
    "casn-dqn-q": ("dqn", "casn"),
    "dqn-q": ("dqn", "uniform"),
}


class ConfigError(ValueError):
    """A bad configuration value; the message names the file and the field."""


# -- the shared parts --------------------------------------------------------------------------
@dataclass
class EnvConfig:
    """The training :class:`~casn_marl.torchrl.CASNEnv` (``[env]``).

    Attributes:
        curriculum: a curriculum TOML file (``curricula/``), or None for ``n_humans``.
        n_humans: worker count when no curriculum is given.
        max_humans: worker slots (the curriculum's largest stage must fit).
        human_policy: the workers' policy.
        action_frame: ``"goal"`` (x toward the goal: a policy head can tell which action
            leads there) or CrowdNav's ``"world"``.
        casn_discomfort_factor: eq. 4's penalty factor f per worker type (normal,
            load-carrying, in-activity) under ``reward = "casn"``. The paper "tried
            different reward factors" and gives none, only that the zones of the two
            special groups are "enforced greatly" compared to normal workers: CrowdNav's 0.5
            for normal workers, 1.5 and 2.5 for the others (at 2.5, the deepest intrusion
            into a 0.4 m zone costs a step what a collision costs). ``reward = "uniform"``
            keeps CrowdNav's 0.5 for everyone; ``[env.world] discomfort_factor`` overrides
            both.
        world: extra :class:`~casn_marl.config.CrowdConfig` fields (``[env.world]``).
    """

    curriculum: str | None = "curricula/density_5_to_10.toml"
    n_humans: int = 5
    max_humans: int = 10
    human_policy: str = "orca"
    action_frame: str = "goal"
    casn_discomfort_factor: list = field(default_factory=lambda: [0.5, 1.5, 2.5])
    world: dict = field(default_factory=dict)

    def check(self, where: str) -> None:
        if self.curriculum in ("", "none"):
            self.curriculum = None
        _positive(self, where, "max_humans")
        _int(self, where, "n_humans", low=0)
        if self.n_humans > self.max_humans:
            raise ConfigError(f"{where}n_humans: {self.n_humans} exceeds max_humans")
        _choice(self, where, "action_frame", ("goal", "world"))
        f = self.casn_discomfort_factor
        if (
            not isinstance(f, list | tuple)
            or len(f) != 3
            or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in f)
            or not all(math.isfinite(x) and x >= 0 for x in f)
        ):
            raise ConfigError(
                f"{where}casn_discomfort_factor: expected 3 finite numbers >= 0 "
                f"(normal, load-carrying, in-activity), got {f!r}"
            )
        self.casn_discomfort_factor = [float(x) for x in f]


#: Collector backends: this process, K processes on this machine, or K Ray actors.
BACKENDS = ("single", "multi", "ray")
#: The first episode seed of a run's collector worker (see :mod:`casn_marl.seeds`).
episode_seed_base = run_seed_base


@dataclass
class CollectorConfig:
    """TorchRL's collector over the env (``[collector]``).

    Attributes:
        num_envs: B, environments stepped together by each worker.
        frames_per_batch: frames per collected batch, all workers together; rounded up
            to a multiple of ``workers * num_envs`` (:attr:`frames`), so ``--num-envs``
            alone always works.
        device: torch device of the env, the networks and the updates.
        backend: ``"single"`` (TorchRL's ``Collector`` in this process), ``"multi"``
            (``MultiSyncCollector``: ``workers`` processes on this machine) or ``"ray"``
            (``RayCollector``: ``workers`` Ray actors).
        workers: K, collecting processes or actors (1 for ``"single"``).
        ray_address: the Ray cluster to join (``"auto"`` or ``"host:port"``); None
            starts a local Ray of ``workers`` CPUs, without its dashboard.
    """

    num_envs: int = 1024
    frames_per_batch: int = 16384
    device: str = "cpu"
    backend: str = "single"
    workers: int = 1
    ray_address: str | None = None

    def check(self, where: str) -> None:
        _positive(self, where, "num_envs")
        _positive(self, where, "frames_per_batch")
        if not isinstance(self.device, str):
            raise ConfigError(f"{where}device: expected a string, got {self.device!r}")
        _choice(self, where, "backend", BACKENDS)
        _int(self, where, "workers", low=1, high=MAX_WORKERS)
        if self.backend == "single" and self.workers != 1:
            raise ConfigError(
                f"{where}workers: the single collector has 1 worker, got {self.workers}; "
                "choose backend 'multi' or 'ray' for more"
            )
        if self.ray_address is not None:
            if self.backend != "ray":
                raise ConfigError(
                    f"{where}ray_address: only the 'ray' backend joins a cluster, "
                    f"not {self.backend!r}"
                )
            if not _is_ray_address(self.ray_address):
                raise ConfigError(
                    f"{where}ray_address: expected 'auto' or 'host:port', got {self.ray_address!r}"
                )
        if self.backend == "ray" and importlib.util.find_spec("ray") is None:
            raise ConfigError(
                f"{where}backend: 'ray' needs the ray package: pip install 'casn-marl[ray]'"
            )

    @property
    def frames(self) -> int:
        """Frames per batch actually collected: ``workers * num_envs * steps``."""
        step = self.workers * self.num_envs
        return step * -(-self.frames_per_batch // step)


def _is_ray_address(value) -> bool:
    """``"auto"``, or ``host:port`` with a port in 1-65535."""
    if value == "auto":
        return True
    if not isinstance(value, str):
        return False
    host, sep, port = value.rpartition(":")
    return bool(sep and host and port.isdigit() and 0 < int(port) < 65536)


@dataclass
class ImitationConfig:
    """CrowdNav's warm start from ORCA demonstrations (``[imitation]``).

    Attributes:
        episodes: demonstrations (CrowdNav 3000; 0 = no warm start).
        epochs, lr, batch_size: the cloning's passes, rate and minibatch.
        safety_space: added to every agent's ORCA radius in the robot's ORCA (0.15).
        success_only: clone successful demonstrations only.
        fit_value: policy learners also regress their critic to the demonstrations'
            returns (it doubles the cloning's cost; the critic otherwise learns in RL).
    """

    episodes: int = 0
    epochs: int = 50
    lr: float = 0.01
    batch_size: int = 100
    safety_space: float = 0.15
    success_only: bool = False
    fit_value: bool = False

    def check(self, where: str) -> None:
        _int(self, where, "episodes", low=0)
        _positive(self, where, "epochs")
        _positive(self, where, "batch_size")
        _float(self, where, "lr", low=0, open_low=True)
        _float(self, where, "safety_space", low=0)
        _bool(self, where, "success_only")
        _bool(self, where, "fit_value")


@dataclass
class EvalConfig:
    """The test cases played after training (``[eval]``).

    Attributes:
        episodes: CrowdNav's test cases from seed 1000 (500; 0 = none).
        n_humans: the worker counts evaluated.
    """

    episodes: int = 500
    n_humans: list = field(default_factory=lambda: [5, 10])

    def check(self, where: str) -> None:
        _int(self, where, "episodes", low=0)
        if not isinstance(self.n_humans, list) or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in self.n_humans
        ):
            raise ConfigError(f"{where}n_humans: expected a list of counts, got {self.n_humans!r}")


@dataclass
class TrainConfig:
    """What every learner shares; subclasses add their ``loss`` and ``optim`` tables.

    Attributes:
        learner: which training loop runs (:data:`LEARNERS`).
        reward: ``"casn"`` (eq. 4) or ``"uniform"``.
        algo: the paper's name for the pair, for tables (set from ``--algo``).
        episodes: training episodes; the run stops at the first of ``episodes``, ``frames``.
        frames: optional frame budget (env steps over all envs).
        gamma: discount per second, applied per step as ``gamma ** (dt * v_pref)``; also
            the env's, so the logged ``discounted_return`` uses it.
        seed: the run's seed: torch's RNG and the block of training episode seeds
            (:func:`episode_seed_base`; 0 <= seed < 2**22).
        checkpoint_every: checkpoint period in collected batches.
        logger: TorchRL logger: ``"csv"``, ``"tensorboard"`` or ``"wandb"``.
    """

    learner: str = "ppo"
    reward: str = "casn"
    algo: str = ""
    episodes: int = 10_000
    frames: int | None = None
    gamma: float = 0.9
    seed: int = 2000
    checkpoint_every: int = 10
    logger: str = "csv"
    env: EnvConfig = field(default_factory=EnvConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def check(self, where: str = "") -> None:
        _choice(self, where, "reward", ("casn", "uniform"))
        _positive(self, where, "episodes")
        if self.frames is not None:
            _positive(self, where, "frames")
        _float(self, where, "gamma", low=0, high=1, open_low=True)
        _int(self, where, "seed", low=0, high=MAX_RUN_SEED - 1)
        _positive(self, where, "checkpoint_every")
        _choice(self, where, "logger", ("csv", "tensorboard", "wandb"))
        if not self.algo:
            self.algo = next(
                (a for a, pair in ALGORITHMS.items() if pair == (self.learner, self.reward)),
                f"{self.learner}-{self.reward}",
            )
        for part in ("env", "collector", "imitation", "eval", "loss", "optim"):
            value = getattr(self, part, None)
            if value is not None:
                value.check(f"{where}{part}.")

    @property
    def step_gamma(self) -> float:
        """CrowdNav's per-step discount ``gamma ** (dt * v_pref)`` at dt 0.25, v_pref 1."""
        return self.gamma**0.25

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# -- PPO ----------------------------------------------------------------------------------------
@dataclass
class PPOLoss:
    """``ClipPPOLoss`` and GAE (``[loss]``)."""

    clip_epsilon: float = 0.2
    entropy_coef: float = 0.01
    critic_coef: float = 1.0
    lmbda: float = 0.95

    def check(self, where: str) -> None:
        _float(self, where, "clip_epsilon", low=0, open_low=True)
        _float(self, where, "entropy_coef", low=0)
        _float(self, where, "critic_coef", low=0)
        _float(self, where, "lmbda", low=0, high=1)


@dataclass
class PPOOptim:
    """Adam over the actor and the critic (``[optim]``): ``epochs`` passes over each
    batch in minibatches of ``minibatch_size`` frames drawn without replacement."""

    lr: float = 3e-4
    epochs: int = 2
    minibatch_size: int = 4096
    max_grad_norm: float = 0.5

    def check(self, where: str) -> None:
        _float(self, where, "lr", low=0, open_low=True)
        _positive(self, where, "epochs")
        _positive(self, where, "minibatch_size")
        _float(self, where, "max_grad_norm", low=0, open_low=True)


@dataclass
class PPOConfig(TrainConfig):
    """PPO (``learner = "ppo"``)."""

    learner: str = "ppo"
    loss: PPOLoss = field(default_factory=PPOLoss)
    optim: PPOOptim = field(default_factory=PPOOptim)


# -- TRPO ---------------------------------------------------------------------------------------
@dataclass
class TRPOLoss:
    """The trust-region step (``[loss]``).

    Attributes:
        max_kl: bound on the mean ``KL(old || new)``.
        lmbda: GAE lambda.
        damping: added to the Fisher-vector product.
        cg_iters: conjugate-gradient iterations.
        fisher_fraction: share of the batch the Fisher-vector products use (Schulman
            et al.: 10 %).
        backtrack_coeff: the line search's shrink factor, from the full natural step
            down (Schulman et al.: 0.5).
    """

    max_kl: float = 0.01
    lmbda: float = 0.95
    damping: float = 0.1
    cg_iters: int = 10
    fisher_fraction: float = 0.1
    backtrack_coeff: float = 0.5

    def check(self, where: str) -> None:
        _float(self, where, "max_kl", low=0, open_low=True)
        _float(self, where, "lmbda", low=0, high=1)
        _float(self, where, "damping", low=0)
        _positive(self, where, "cg_iters")
        _float(self, where, "fisher_fraction", low=0, high=1, open_low=True)
        _float(self, where, "backtrack_coeff", low=0, high=1, open_low=True)
        if self.backtrack_coeff == 1:
            raise ConfigError(f"{where}backtrack_coeff: expected < 1, got 1")


@dataclass
class TRPOOptim:
    """The value function's Adam regression (``[optim]``)."""

    value_lr: float = 1e-3
    value_epochs: int = 2
    value_minibatch_size: int = 4096

    def check(self, where: str) -> None:
        _float(self, where, "value_lr", low=0, open_low=True)
        _positive(self, where, "value_epochs")
        _positive(self, where, "value_minibatch_size")


@dataclass
class TRPOConfig(TrainConfig):
    """TRPO (``learner = "trpo"``)."""

    learner: str = "trpo"
    loss: TRPOLoss = field(default_factory=TRPOLoss)
    optim: TRPOOptim = field(default_factory=TRPOOptim)


# -- value-based (the paper's DQN: CrowdNav's deep V-learning) -------------------------------
#: What a kept timeout's last step targets (``[loss] timeout_target``).
TIMEOUT_TARGETS = ("bootstrap", "zero")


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
            (:class:`~casn_marl.algorithms.sarl.CompiledValue`): about 1.5 times the
            lookahead's speed and 1.2 times the training's on the 2-core CPU here, after
            a compile of about 12 s; values equal to float rounding, not to the bit;
            eager if compiling fails (inductor needs a C++ compiler). A run that used it
            is evaluated with it.
    """

    drop_timeouts: bool = True
    timeout_target: str = "bootstrap"
    target_update_episodes: int = 50
    lookahead_terminal: str = "bootstrap"
    compile_lookahead: bool = False

    def check(self, where: str) -> None:
        _bool(self, where, "drop_timeouts")
        _choice(self, where, "timeout_target", TIMEOUT_TARGETS)
        if self.drop_timeouts and self.timeout_target != "bootstrap":
            raise ConfigError(
                f"{where}timeout_target: {self.timeout_target!r} needs drop_timeouts = false"
                " (dropped timeouts have no target)"
            )
        _positive(self, where, "target_update_episodes")
        _choice(self, where, "lookahead_terminal", TERMINAL_SCORES)
        _bool(self, where, "compile_lookahead")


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

    optimizer: str = "sgd"
    lr: float = 1e-3
    momentum: float = 0.9
    batch_size: int = 1024
    updates_per_frame: float = 0.01
    buffer_size: int = 100_000
    eps_start: float = 0.5
    eps_end: float = 0.1
    eps_decay_episodes: int = 5000
    keep_demonstrations: bool = True

    def check(self, where: str) -> None:
        _choice(self, where, "optimizer", ("sgd", "adam"))
        _float(self, where, "lr", low=0, open_low=True)
        _float(self, where, "momentum", low=0, high=1)
        _positive(self, where, "batch_size")
        _float(self, where, "updates_per_frame", low=0)
        _positive(self, where, "buffer_size")
        _float(self, where, "eps_start", low=0, high=1)
        _float(self, where, "eps_end", low=0, high=1)
        _positive(self, where, "eps_decay_episodes")
        _bool(self, where, "keep_demonstrations")
        if self.batch_size > self.buffer_size:
            raise ConfigError(
                f"{where}batch_size: {self.batch_size} exceeds buffer_size={self.buffer_size}"
            )


@dataclass
class ValueConfig(TrainConfig):
    """The value-based learner (``learner = "value"``): the paper's CASN-DQN / DQN."""

    learner: str = "value"
    loss: ValueLoss = field(default_factory=ValueLoss)
    optim: ValueOptim = field(default_factory=ValueOptim)


# -- model-free DQN ----------------------------------------------------------------------------
@dataclass
class DQNLossConfig:
    """TorchRL's ``DQNLoss`` (``[loss]``); ``tau`` > 0 switches to a soft target update."""

    double_dqn: bool = True
    loss_function: str = "smooth_l1"
    target_update_episodes: int = 50
    tau: float = 0.0

    def check(self, where: str) -> None:
        _bool(self, where, "double_dqn")
        _choice(self, where, "loss_function", ("smooth_l1", "l2", "l1"))
        _positive(self, where, "target_update_episodes")
        _float(self, where, "tau", low=0, high=1)


@dataclass
class DQNOptim(ValueOptim):
    """Adam on replay minibatches (``[optim]``); the fields of :class:`ValueOptim` but
    ``momentum``, plus gradient clipping."""

    updates_per_frame: float = 0.0025
    max_grad_norm: float = 10.0

    def check(self, where: str) -> None:
        super().check(where)
        _float(self, where, "max_grad_norm", low=0, open_low=True)


@dataclass
class DQNConfig(TrainConfig):
    """Model-free DQN (``learner = "dqn"``)."""

    learner: str = "dqn"
    loss: DQNLossConfig = field(default_factory=DQNLossConfig)
    optim: DQNOptim = field(default_factory=DQNOptim)


#: Each learner's configuration class.
LEARNERS = {"ppo": PPOConfig, "trpo": TRPOConfig, "value": ValueConfig, "dqn": DQNConfig}


def config_class(learner: str) -> type[TrainConfig]:
    if learner not in LEARNERS:
        raise ConfigError(f"learner: unknown {learner!r}; choose one of {sorted(LEARNERS)}")
    return LEARNERS[learner]


# -- reading -----------------------------------------------------------------------------------
def config_from_dict(data: dict, source: str = "<config>") -> TrainConfig:
    """Build and validate a learner's config from nested tables (a parsed TOML file).

    Raises:
        ConfigError: naming ``source`` and the dotted field, for an unknown key, a value of
            the wrong type, or one out of range.
    """
    data = dict(data)
    learner = data.get("learner", "ppo")
    if "algo" in data and data["algo"]:
        algo = data["algo"]
        if algo not in ALGORITHMS:
            raise ConfigError(
                f"{source}: algo: unknown {algo!r}; choose one of {sorted(ALGORITHMS)}"
            )
        learner, reward = ALGORITHMS[algo]
        data.update(learner=learner, reward=reward)
    cls = config_class(learner)
    cfg = _build(cls, data, f"{source}: ")
    try:
        cfg.check()
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return cfg


def load_config(path: str | Path | None, overrides: dict | None = None) -> TrainConfig:
    """Read a trainer TOML file, apply dotted ``overrides`` (``{"optim.lr": 1e-4}``).

    ``path`` may name a shipped file (``trainers/trpo.toml``) from any directory; see
    :func:`~casn_marl.shipped.shipped_file`.

    Raises:
        ConfigError: a missing or unreadable file, invalid TOML, or a bad field.
    """
    data: dict = {}
    source = "<defaults>"
    if path is not None:
        path = shipped_file(path)
        source = str(path)
        if not path.is_file():
            raise ConfigError(f"{source}: not a file")
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{source}: invalid TOML: {exc}") from None
    overrides = dict(overrides or {})
    wanted = overrides.get("learner")
    if wanted is not None and "learner" in data and data["learner"] != wanted:
        raise ConfigError(
            f"{source}: configures the {data['learner']!r} learner, not {wanted!r}; "
            f"pass trainers/{wanted}.toml (or your own file) with --config"
        )
    for key, value in overrides.items():
        _set_dotted(data, key, value)
    return config_from_dict(data, source)


def parse_overrides(items: list[str]) -> dict:
    """``KEY=VALUE`` strings, each value read as TOML (``0.05``, ``true``, ``"orca"``),
    a bare word as a string."""
    out = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = raw
    return out


def _set_dotted(data: dict, key: str, value) -> None:
    *parents, leaf = key.split(".")
    node = data
    for p in parents:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{key}: {p} is not a table")
    node[leaf] = value


def _build(cls, data, where: str):
    """``cls`` from a dict, recursing into dataclass fields; unknown keys raise."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where.rstrip('.: ')}: expected a table, got {data!r}")
    hints = get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        prefix = where if where.endswith(": ") else where
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key; expected one of {sorted(names)}")
    kwargs = {}
    for f in fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            value = _build(hint, value, f"{where}{f.name}.")
        elif f.name == "world" and not isinstance(value, dict):
            raise ConfigError(f"{where}{f.name}: expected a table, got {value!r}")
        kwargs[f.name] = value
    return cls(**kwargs)


# -- checks (each names the field) --------------------------------------------------------------
def _int(obj, where, name, low=None, high=None):
    v = getattr(obj, name)
    if not isinstance(v, int) or isinstance(v, bool):
        raise ConfigError(f"{where}{name}: expected an integer, got {v!r}")
    if (low is not None and v < low) or (high is not None and v > high):
        raise ConfigError(f"{where}{name}: expected {low} <= {name} <= {high}, got {v!r}")


def _positive(obj, where, name):
    v = getattr(obj, name)
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise ConfigError(f"{where}{name}: expected a positive integer, got {v!r}")


def _float(obj, where, name, low=None, high=None, open_low=False):
    v = getattr(obj, name)
    if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
        raise ConfigError(f"{where}{name}: expected a finite number, got {v!r}")
    if low is not None and (v < low or (open_low and v == low)):
        raise ConfigError(f"{where}{name}: expected {'>' if open_low else '>='} {low}, got {v!r}")
    if high is not None and v > high:
        raise ConfigError(f"{where}{name}: expected <= {high}, got {v!r}")
    setattr(obj, name, float(v))


def _bool(obj, where, name):
    v = getattr(obj, name)
    if not isinstance(v, bool):
        raise ConfigError(f"{where}{name}: expected true or false, got {v!r}")


def _choice(obj, where, name, choices: tuple[str, ...]):
    v = getattr(obj, name)
    if v not in choices:
        raise ConfigError(f"{where}{name}: unknown {v!r}; choose one of {list(choices)}")
