"""Run configuration of the trainers: one dataclass, read from the trainers' TOML files."""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

__all__ = ["RunConfig", "ALGORITHMS", "TRAINER_CONFIGS"]

#: Each ``--algo`` name: (learner, reward). "casn-*" use eq. 4's per-type zones, the
#: others CrowdNav's uniform 0.2 m zone (the paper's "DQN" baseline).
#:
#: The paper's DQN is CrowdNav's value-based DQN: its equation is the state value
#: ``V*(s) = sum gamma^(t v_pref) R``, learned with a value network and a one-step lookahead
#: (its CASN-DQN time at 5 humans, 10.55 s, is CrowdNav's published SARL figure). So
#: ``casn-dqn`` and ``dqn`` run the ``"sarl"`` learner (deep V-learning with the SARL
#: network); ``sarl`` / ``casn-sarl`` are the same learner under its baseline name.
#: ``casn-dqn-q`` / ``dqn-q`` are model-free DQN on TorchRL's ``DQNLoss`` over the 81-way Q
#: head, which does not learn to reach the goal in our budgets (docs/results.md).
ALGORITHMS = {
    "casn-dqn": ("sarl", "casn"),
    "dqn": ("sarl", "uniform"),
    "sarl": ("sarl", "uniform"),
    "casn-sarl": ("sarl", "casn"),
    "casn-dqn-q": ("dqn", "casn"),
    "dqn-q": ("dqn", "uniform"),
    "casn-trpo": ("trpo", "casn"),
    "trpo": ("trpo", "uniform"),
    "ppo": ("ppo", "casn"),
    "casn-ppo": ("ppo", "casn"),
}

#: The trainer TOML (``trainers/<name>.toml``) each ``--algo`` reads by default.
TRAINER_CONFIGS = {
    "casn-dqn": "dqn",
    "dqn": "dqn",
    "sarl": "sarl",
    "casn-sarl": "sarl",
    "casn-dqn-q": "dqn_q",
    "dqn-q": "dqn_q",
    "casn-trpo": "trpo",
    "trpo": "trpo",
    "ppo": "ppo",
    "casn-ppo": "ppo",
}


@dataclass
class RunConfig:
    """Everything a training run needs; defaults follow the paper (section 3.3).

    Attributes:
        algo: one of :data:`ALGORITHMS`.
        curriculum: a curriculum TOML file (``curricula/``), or None for ``n_humans``.
        n_humans: worker count when no curriculum is given.
        max_humans: worker slots (the curriculum's largest stage must fit).
        episodes: training episodes (paper: 10,000); the run stops at the first of
            ``episodes`` and ``frames``.
        frames: optional frame budget (env steps over all envs).
        num_envs: environments stepped together.
        frames_per_batch: frames per collected batch.
        lr: learning rate (paper 0.001).
        gamma: discount per second, applied per step as gamma**(dt * v_pref) (paper 0.9).
        batch_size: replay minibatch (paper 100).
        optim_steps_per_batch: gradient steps per collected batch (off-policy learners).
        eps_start, eps_end, eps_decay_episodes: epsilon-greedy schedule (0.5 to 0.1 over
            the first 5,000 episodes).
        buffer_size: replay capacity (CrowdNav 100,000).
        target_update_episodes: hard target copy period in episodes (CrowdNav 50);
            ``tau`` > 0 switches to a soft update instead.
        imitation_episodes: ORCA demonstrations for the warm start (CrowdNav 3000; 0 = off).
        imitation_epochs, imitation_lr, imitation_safety_space: the warm start's settings;
            ``imitation_success_only`` clones successful demonstrations only.
        drop_timeouts: SARL keeps only success and collision episodes in memory (CrowdNav).
        max_kl, lmbda, value_epochs: TRPO; clip_epsilon, ppo_epochs, entropy_coef: PPO.
        checkpoint_every: checkpoint period in collected batches.
        eval_episodes: test cases evaluated at the end (CrowdNav 500), at 5 and 10 workers.
        seed: base of the training episode seeds (CrowdNav: 2000).
        device: torch device.
        human_policy: the workers' policy.
        logger: "csv", "tensorboard" or "wandb".
        action_frame: the robot's action frame (``CrowdConfig.action_frame``): ``"goal"``,
            so that a Q or policy head over the goal-frame observation can tell which action
            leads to the goal (CrowdNav's world frame only suits the lookahead of SARL).
        world: extra :class:`~casn_marl.config.CrowdConfig` fields for the training env
            (a ``[world]`` table in TOML), e.g. ``static_in_activity = true``.
    """

    algo: str = "casn-dqn"
    curriculum: str | None = "curricula/density_5_to_10.toml"
    n_humans: int = 5
    max_humans: int = 10
    episodes: int = 10_000
    frames: int | None = None
    num_envs: int = 32
    frames_per_batch: int = 256
    lr: float = 1e-3
    gamma: float = 0.9
    batch_size: int = 100
    optim_steps_per_batch: int = 8
    eps_start: float = 0.5
    eps_end: float = 0.1
    eps_decay_episodes: int = 5_000
    buffer_size: int = 100_000
    target_update_episodes: int = 50
    tau: float = 0.0
    double_dqn: bool = True
    imitation_episodes: int = 0
    imitation_epochs: int = 50
    imitation_lr: float = 0.01
    imitation_safety_space: float = 0.15
    imitation_success_only: bool = False
    drop_timeouts: bool = True
    max_kl: float = 0.01
    lmbda: float = 0.95
    value_epochs: int = 5
    clip_epsilon: float = 0.2
    ppo_epochs: int = 4
    entropy_coef: float = 0.01
    checkpoint_every: int = 50
    eval_episodes: int = 500
    seed: int = 2000
    device: str = "cpu"
    human_policy: str = "orca"
    logger: str = "csv"
    action_frame: str = "goal"
    world: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        if self.curriculum in ("", "none"):  # the CLI's --curriculum none
            self.curriculum = None
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo: unknown {self.algo!r}; choose one of {sorted(ALGORITHMS)}")
        for name in (
            "episodes",
            "num_envs",
            "frames_per_batch",
            "batch_size",
            "optim_steps_per_batch",
            "buffer_size",
            "checkpoint_every",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive int, got {value!r}")
        if self.frames_per_batch % self.num_envs:
            raise ValueError(
                f"frames_per_batch: {self.frames_per_batch} is not a multiple of "
                f"num_envs={self.num_envs}"
            )
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma: expected 0 < gamma <= 1, got {self.gamma!r}")
        if self.logger not in ("csv", "tensorboard", "wandb"):
            raise ValueError(f"logger: unknown {self.logger!r}; choose csv, tensorboard or wandb")

    @property
    def learner(self) -> str:
        return ALGORITHMS[self.algo][0]

    @property
    def reward(self) -> str:
        return ALGORITHMS[self.algo][1]

    @classmethod
    def from_file(cls, path: str | Path | None = None, **overrides) -> RunConfig:
        """Read a trainer TOML file (a flat table of fields), then apply ``overrides``.

        Raises:
            ValueError: an unknown key, naming the file and the key.
        """
        data = {}
        if path is not None:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        names = {f.name for f in fields(cls)} - {"extra"}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"{path}: unknown key(s) {unknown}")
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"unknown run option(s) {unknown}")
        data.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**data)

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k != "extra"}
