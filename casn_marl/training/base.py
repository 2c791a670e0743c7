"""What every learner's configuration shares: the run's fields and the shared tables.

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
[loss]                   # the learner's own loss table (in the learner's module)
[optim]                  # the learner's own optim table (in the learner's module)
[imitation]              # ImitationConfig: the ORCA warm start
[eval]                   # EvalConfig: the test cases after training
```

Every field has one meaning in every learner; its check is declared on the field
(:mod:`casn_marl.checks`). The paper's names (``--algo casn-dqn``, ``casn-trpo``,
``dqn``...) are pairs of ``(learner, reward)`` in :data:`ALGORITHMS`. Reading the files
is :mod:`casn_marl.training.loading`.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from dataclasses import dataclass, field

from ..algorithms.critic_lookahead import DEFAULT_LOOKAHEAD_PRIOR, PLAYS
from ..checks import (
    Apply,
    Bool,
    ConfigError,
    Device,
    Float,
    Int,
    OneOf,
    Optional,
    Positive,
    check,
    validate,
)
from ..config import DISCOMFORT_FACTORS, LIMITS, CrowdConfig
from ..seeds import MAX_RUN_SEED, MAX_WORKERS, WORKER_SEED_STRIDE, run_seed_base

__all__ = [
    "ALGORITHMS",
    "BACKENDS",
    "DEFAULT_ALGO",
    "ConfigError",
    "EnvConfig",
    "CollectorConfig",
    "ImitationConfig",
    "EvalConfig",
    "TrainConfig",
    "episode_seed_base",
    "step_discount",
    "world_settings",
]

#: The paper's ``--algo`` names: ``(learner, reward)``. The paper's DQN is CrowdNav's
#: value-based deep V-learning (a value network and a one-step lookahead, learner
#: ``"value"``: :mod:`casn_marl.training.v_learning`); ``casn-dqn-q`` / ``dqn-q`` are
#: model-free DQN on TorchRL's ``DQNLoss`` (learner ``"dqn"``:
#: :mod:`casn_marl.training.q_learning`).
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

#: What ``casn train`` runs without ``--algo`` or ``--config``, and ``make train``
#: (``casn train-default``): CASN-TRPO, whose warm start is a good robot within minutes
#: and whose evaluation is quick (the value learner's lookahead is the slowest).
DEFAULT_ALGO = "casn-trpo"

#: The learners with an actor and a critic (``[eval] play = "lookahead"``).
CRITIC_LEARNERS = ("trpo", "ppo")

#: Collector backends: this process, K processes on this machine, or K Ray actors.
BACKENDS = ("single", "multi", "ray")
#: The first episode seed of a run's collector worker (see :mod:`casn_marl.seeds`).
episode_seed_base = run_seed_base


def step_discount(gamma: float, world: CrowdConfig) -> float:
    """CrowdNav's per-step discount ``gamma ** (time_step * robot_v_pref)`` of a world.

    Args:
        gamma: discount per second of travel at the robot's preferred speed.
        world: the env's :class:`~casn_marl.config.CrowdConfig` (``time_step`` in s,
            ``robot_v_pref`` in m/s).
    """
    return gamma ** (world.time_step * world.robot_v_pref)


def world_settings(cfg) -> dict:
    """The :class:`~casn_marl.config.CrowdConfig` fields a run's env sets besides its
    worker counts: the action frame, the discount, the reward (eq. 4's factors under
    ``"casn"``), then ``[env.world]``'s own."""
    e = cfg.env
    world = {"action_frame": e.action_frame, "gamma": cfg.gamma, "reward": cfg.reward}
    if cfg.reward == "casn":
        world["discomfort_factor"] = tuple(e.casn_discomfort_factor)
    world.update(e.world)
    return world


def _factors(name: str, value):
    """eq. 4's three penalty factors (normal, load-carrying, in-activity), as floats."""
    from ..checks import is_real

    if (
        not isinstance(value, list | tuple)
        or len(value) != 3
        or not all(is_real(x) and x >= 0 for x in value)
    ):
        raise ValueError(
            f"{name}: expected 3 finite numbers >= 0 "
            f"(normal, load-carrying, in-activity), got {value!r}"
        )
    return [float(x) for x in value]


#: Upper bounds of a run's sizes, so a typo fails on load and not hours into a run:
#: training episodes fit one worker's block of seeds (:mod:`casn_marl.seeds`); the rest
#: bound what is held in memory at once (demonstrations, test cases, batches).
MAX_EPISODES = WORKER_SEED_STRIDE
MAX_FRAMES = 2**50
MAX_BATCH = 2**24  # frames per batch, minibatches, replay buffers
MAX_DEMONSTRATIONS = 100_000  # CrowdNav 3000
MAX_EVAL_EPISODES = 100_000  # CrowdNav 500
MAX_EPOCHS = 10_000


def _text(name: str, value):
    if not isinstance(value, str):
        raise ValueError(f"{name}: expected a string, got {value!r}")
    return value


def _human_policy(name: str, value):
    """A registered human policy's name (:func:`~casn_marl.humans.available_human_policies`,
    read when the file is)."""
    from ..humans import available_human_policies

    registered = available_human_policies()
    if not isinstance(value, str) or value not in registered:
        raise ValueError(f"{name}: unknown {value!r}; registered: {registered}")
    return value


def _table(name: str, value):
    if not isinstance(value, dict):
        raise ValueError(f"{name}: expected a table, got {value!r}")
    return value


def _is_ray_address(value) -> bool:
    """``"auto"``, or ``host:port`` with a port in 1-65535."""
    if value == "auto":
        return True
    host, sep, port = value.rpartition(":") if isinstance(value, str) else ("", "", "")
    return bool(sep and host and port.isdigit() and 0 < int(port) < 65536)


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
            load-carrying, in-activity) under ``reward = "casn"``; default the world's
            (:data:`~casn_marl.config.DISCOMFORT_FACTORS`: 0.5, 1.5, 2.5).
            ``reward = "uniform"`` keeps CrowdNav's 0.5 for everyone; ``[env.world]
            discomfort_factor`` overrides both.
        world: extra :class:`~casn_marl.config.CrowdConfig` fields (``[env.world]``).
    """

    curriculum: str | None = field(
        default="curricula/density_5_to_10.toml", metadata=check(Optional(Apply(_text)))
    )
    n_humans: int = field(default=5, metadata=check(Int(low=0, high=LIMITS["humans"])))
    max_humans: int = field(default=10, metadata=check(Positive(high=LIMITS["humans"])))
    human_policy: str = field(default="orca", metadata=check(Apply(_human_policy)))
    action_frame: str = field(default="goal", metadata=check(OneOf(["goal", "world"])))
    casn_discomfort_factor: list = field(
        default_factory=lambda: list(DISCOMFORT_FACTORS["casn"]), metadata=check(_factors)
    )
    world: dict = field(default_factory=dict, metadata=check(_table))

    def check_rules(self, where: str) -> None:
        if self.curriculum in ("", "none"):
            self.curriculum = None
        if self.n_humans > self.max_humans:
            raise ConfigError(f"{where}n_humans: {self.n_humans} exceeds max_humans")

    def world_setting(self, name: str):
        """A :class:`~casn_marl.config.CrowdConfig` field of the world this table
        describes: ``world``'s value, else the default."""
        return self.world.get(name, getattr(CrowdConfig, name))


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

    num_envs: int = field(default=1024, metadata=check(Positive(high=LIMITS["envs"])))
    frames_per_batch: int = field(default=16384, metadata=check(Positive(high=MAX_BATCH)))
    device: str = field(default="cpu", metadata=check(Device()))
    backend: str = field(default="single", metadata=check(OneOf(list(BACKENDS))))
    workers: int = field(default=1, metadata=check(Int(low=1, high=MAX_WORKERS)))
    ray_address: str | None = None

    def check_rules(self, where: str) -> None:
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


@dataclass
class ImitationConfig:
    """CrowdNav's warm start from ORCA demonstrations (``[imitation]``).

    Attributes:
        episodes: demonstrations (CrowdNav 3000; 0 = no warm start).
        epochs, lr, batch_size: the cloning's passes, rate and minibatch.
        safety_space: added to every agent's ORCA radius in the robot's ORCA (0.15 m).
        success_only: clone successful demonstrations only.
        fit_value: policy learners also regress their critic to the demonstrations'
            returns (it doubles the cloning's cost; the critic otherwise learns in RL).
    """

    episodes: int = field(default=0, metadata=check(Int(low=0, high=MAX_DEMONSTRATIONS)))
    epochs: int = field(default=50, metadata=check(Positive(high=MAX_EPOCHS)))
    lr: float = field(default=0.01, metadata=check(Float(low=0, open_low=True)))
    batch_size: int = field(default=100, metadata=check(Positive(high=MAX_BATCH)))
    safety_space: float = field(default=0.15, metadata=check(Float(low=0)))
    success_only: bool = field(default=False, metadata=check(Bool()))
    fit_value: bool = field(default=False, metadata=check(Bool()))


def _counts(name: str, value):
    from ..checks import is_int

    top = LIMITS["humans"]
    if not isinstance(value, list) or not all(is_int(n) and 0 <= n <= top for n in value):
        raise ValueError(f"{name}: expected a list of counts in [0, {top}], got {value!r}")
    return value


@dataclass
class EvalConfig:
    """The test cases played after training (``[eval]``).

    Attributes:
        episodes: CrowdNav's test cases from seed 1000 (500; 0 = none).
        n_humans: the worker counts evaluated.
        play: how the run's ``policy.pt`` acts, here and wherever it is played:
            ``"actor"`` (the actor's mode) or ``"lookahead"`` (actor-critic learners:
            one step of lookahead on the critic, with the actor as a prior;
            :func:`~casn_marl.algorithms.critic_lookahead.critic_lookahead`).
        lookahead_prior: under ``play = "lookahead"``, the weight of the actor's
            log-probabilities in each action's score (0: the critic alone).
    """

    episodes: int = field(default=500, metadata=check(Int(low=0, high=MAX_EVAL_EPISODES)))
    n_humans: list = field(default_factory=lambda: [5, 10], metadata=check(_counts))
    play: str = field(default="actor", metadata=check(OneOf(PLAYS)))
    lookahead_prior: float = field(
        default=DEFAULT_LOOKAHEAD_PRIOR, metadata=check(Float(low=0, high=1e6))
    )


@dataclass
class TrainConfig:
    """What every learner shares; each learner's subclass adds its ``loss`` and ``optim``.

    Attributes:
        learner: which training loop runs (:data:`~casn_marl.training.loading.LEARNERS`).
        reward: ``"casn"`` (eq. 4) or ``"uniform"``.
        algo: the paper's name for the pair, for tables (set from ``--algo``).
        episodes: training episodes; the run stops at the first of ``episodes``, ``frames``.
        frames: optional frame budget (env steps over all envs).
        gamma: discount per second, applied per step as ``gamma ** (dt * v_pref)`` of the
            env's world (:func:`step_discount`); also the env's, so the logged
            ``discounted_return`` uses it.
        seed: the run's seed: torch's RNG and the block of training episode seeds
            (:func:`episode_seed_base`; 0 <= seed < 2**22).
        checkpoint_every: checkpoint period in collected batches.
        logger: TorchRL logger: ``"csv"``, ``"tensorboard"`` or ``"wandb"``.
    """

    learner: str = field(default="ppo", metadata=check(Apply(_text)))
    reward: str = field(default="casn", metadata=check(OneOf(["casn", "uniform"])))
    algo: str = field(default="", metadata=check(Apply(_text)))
    episodes: int = field(default=10_000, metadata=check(Positive(high=MAX_EPISODES)))
    frames: int | None = field(default=None, metadata=check(Optional(Positive(high=MAX_FRAMES))))
    gamma: float = field(default=0.9, metadata=check(Float(low=0, high=1, open_low=True)))
    seed: int = field(default=2000, metadata=check(Int(low=0, high=MAX_RUN_SEED - 1)))
    checkpoint_every: int = field(default=10, metadata=check(Positive()))
    logger: str = field(default="csv", metadata=check(OneOf(["csv", "tensorboard", "wandb"])))
    env: EnvConfig = field(default_factory=EnvConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def check(self, where: str = "") -> None:
        """Validate every field (:func:`~casn_marl.checks.validate`).

        Raises:
            ConfigError: ``<where><dotted field>: ...``.
        """
        validate(self, where, ConfigError)

    def check_rules(self, where: str) -> None:
        # The env's world as make_env builds it, checked now rather than after the run
        # directory exists: env.world's fields, the counts, the batch's worker slots.
        e = self.env
        for name in ("n_humans", "max_humans", "reward"):
            if name in e.world:
                source = "reward" if name == "reward" else f"env.{name}"
                raise ConfigError(
                    f"{where}env.world.{name}: set by {source}; leave it out of [env.world]"
                )
        try:
            world = CrowdConfig.from_kwargs(
                n_humans=e.n_humans, max_humans=e.max_humans, **world_settings(self)
            )
            world.check_batch("collector.num_envs", self.collector.num_envs)
        except ValueError as exc:
            field_name = str(exc).partition(":")[0]
            prefix = "env.world." if field_name in e.world else ""
            if field_name.startswith("unknown config field"):
                prefix = "env.world: "
            if field_name in ("n_humans", "max_humans"):
                prefix = "env."
            raise ConfigError(f"{where}{prefix}{exc}") from None
        if self.eval.play == "lookahead" and self.learner not in CRITIC_LEARNERS:
            raise ConfigError(
                f"{where}eval.play: 'lookahead' plays an actor by its critic; learner "
                f"{self.learner!r} has none (one of {CRITIC_LEARNERS})"
            )
        if not self.algo:
            self.algo = next(
                (a for a, pair in ALGORITHMS.items() if pair == (self.learner, self.reward)),
                f"{self.learner}-{self.reward}",
            )

    @property
    def step_gamma(self) -> float:
        """The per-step discount of the world ``[env]`` describes (:func:`step_discount`;
        CrowdNav's dt 0.25 s and v_pref 1 m/s unless ``env.world`` changes them)."""
        e = self.env
        return self.gamma ** (e.world_setting("time_step") * e.world_setting("robot_v_pref"))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
